"""The detectors of misleading demonstrations, each on data built to trigger it and on data built
not to: LQR experts on textbook systems whose actuator clips, who act late, or whose states are
recorded with measurement noise, beside clean ones (process noise 0.02, action noise 0.1)."""

import pytest
import torch

from robustlqr import F64
from robustlqr.errors import ArgumentError
from robustlqr.experiments.systems import (
    TextbookSystem,
    batch_reactor,
    cart_pole,
    dc_motor,
    double_integrator,
    mass_spring_chain,
)
from robustlqr.imitation.actions import behaviour_cloning, policy_pairs
from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.detectors import expert_delay, measurement_noise, saturation


def demonstrations(
    system: TextbookSystem,
    count: int = 8,
    horizon: int = 60,
    seed: int = 0,
    action_noise: float = 0.1,
    process_noise: float = 0.02,
    clip: torch.Tensor | None = None,
    delay: int = 0,
    state_noise: float = 0.0,
    acts_on_record: bool = False,
) -> list[Trajectory]:
    """`count` runs of u_t = K x_{t-delay} + action noise from x_0 ~ N(0, I) (x_{t-delay} is x_0
    for the first steps), the action clipped to [lower, upper] = clip (2, m) when given; the
    states recorded with N(0, state_noise^2) measurement noise, the expert seeing the true state
    or, with `acts_on_record`, the recorded one."""
    g = torch.Generator().manual_seed(seed)
    K = system.expert_gain()

    def noise(scale: float, size: int) -> torch.Tensor:
        return scale * torch.randn(count, size, dtype=F64, generator=g)

    true = [torch.randn(count, system.n, dtype=F64, generator=g)]
    recorded, actions = [true[0] + noise(state_noise, system.n)], []
    for t in range(horizon):
        seen = recorded[t] if acts_on_record else true[max(t - delay, 0)]
        u = seen @ K.mT + noise(action_noise, system.m)
        if clip is not None:
            u = torch.minimum(torch.maximum(u, clip[0]), clip[1])
        true.append(true[t] @ system.A.mT + u @ system.B.mT + noise(process_noise, system.n))
        recorded.append(true[-1] + noise(state_noise, system.n))
        actions.append(u)
    states, actions_ = torch.stack(recorded, dim=1), torch.stack(actions, dim=1)
    return [Trajectory(states[i], actions_[i]) for i in range(count)]


def relative_error(K: torch.Tensor, K_true: torch.Tensor) -> float:
    return float((K - K_true).norm() / K_true.norm())


def all_actions(trajectories: list[Trajectory]) -> torch.Tensor:
    return torch.cat([t.actions for t in trajectories])


# Saturation.


def mirrored(trajectories: list[Trajectory]) -> list[Trajectory]:
    """The trajectories and their mirror images (x, u) -> (-x, -u), also runs of a linear
    system under an odd (symmetrically clipped) expert: a bound is then met as often as its
    opposite, which a handful of runs from random starts does not ensure."""
    return trajectories + [Trajectory(-t.states, -t.actions) for t in trajectories]


def symmetric_clip(system: TextbookSystem, channels: list[int], level: float, seed: int) -> torch.Tensor:
    """Bounds +-c on `channels` (none on the others), c the `level` quantile of |u| the expert
    applies unclipped. Clipping slows the closed loop, so more than 1 - level of the steps clip:
    the levels below were chosen (measured over seeds 0-2) for 15 to 30 % of clipped steps."""
    c = float(all_actions(demonstrations(system, seed=seed))[:, channels].abs().quantile(level))
    bound = torch.full((system.m,), float("inf"), dtype=F64)
    bound[channels] = c
    return torch.stack([-bound, bound])


@pytest.mark.parametrize(
    "system, channels, level, seed",
    [
        (cart_pole(), [0], 0.95, 0),
        (dc_motor(), [0], 0.85, 1),
        (mass_spring_chain(), [1], 0.85, 2),
        (batch_reactor(), [0], 0.85, 0),
    ],
    ids=["cart-pole", "DC motor", "chain, channel 1", "batch reactor, channel 0"],
)
def test_a_clipped_channel_is_found_at_both_bounds_and_its_steps_censored(
    system: TextbookSystem, channels: list[int], level: float, seed: int
) -> None:
    clip = symmetric_clip(system, channels, level, seed)
    trajectories = mirrored(demonstrations(system, seed=seed, clip=clip))
    found = saturation(trajectories)
    assert found.found and found.code == "saturated_actions"
    for extremes in found.channels:
        clipped = extremes.channel in channels
        assert extremes.lower.saturated == clipped and extremes.upper.saturated == clipped
        if clipped:
            assert extremes.lower.value == pytest.approx(float(clip[0, extremes.channel]))
            assert extremes.upper.value == pytest.approx(float(clip[1, extremes.channel]))
    at_bound = torch.cat([t.actions[:, channels].abs() >= clip[1, channels] for t in trajectories]).any(-1)
    assert torch.equal(torch.cat(found.censored), at_bound)
    assert 0.1 < found.censored_fraction < 0.4
    assert all(c.lower.fraction == c.upper.fraction for c in found.channels)
    assert f"{found.censored_fraction:.1%}" in found.message


@pytest.mark.parametrize(
    "system, level",
    [(cart_pole(), 0.95), (dc_motor(), 0.85), (mass_spring_chain(), 0.9)],
    ids=["cart-pole", "DC motor", "chain"],
)
def test_cloning_on_the_uncensored_steps_recovers_the_gain_that_the_clipped_steps_bias(
    system: TextbookSystem, level: float
) -> None:
    clip = symmetric_clip(system, list(range(system.m)), level, seed=4)
    trajectories = mirrored(demonstrations(system, count=8, seed=4, clip=clip))
    K = system.expert_gain()
    kept = relative_error(behaviour_cloning(saturation(trajectories).censor(trajectories)), K)
    every = relative_error(behaviour_cloning(trajectories), K)
    assert kept < 0.1 < every and kept < every / 4


def test_a_bound_on_one_side_only_is_found_on_that_side() -> None:
    system = double_integrator()
    c = float(all_actions(demonstrations(system, seed=5)).quantile(0.9))
    clip = torch.tensor([[-float("inf")], [c]], dtype=F64)
    channel = saturation(demonstrations(system, seed=5, clip=clip)).channels[0]
    assert channel.upper.saturated and channel.upper.value == pytest.approx(c)
    assert not channel.lower.saturated and channel.lower.fraction < 0.01


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize(
    "system", [cart_pole(), dc_motor(), mass_spring_chain(), batch_reactor()], ids=lambda s: s.name
)
def test_an_expert_that_is_not_clipped_is_not_flagged(system: TextbookSystem, seed: int) -> None:
    trajectories = demonstrations(system, seed=seed)
    found = saturation(trajectories)
    assert not found.found and not torch.cat(found.censored).any()
    assert all(c.lower.fraction < 0.01 and c.upper.fraction < 0.01 for c in found.channels)
    assert "no action channel is clipped" in found.message


def test_a_constant_channel_two_valued_actions_and_zero_actions_are_not_saturation() -> None:
    """A constant channel sits at both extremes at every step, and a bang-bang channel at one or
    the other: neither takes other values, so neither is read as a clipped linear expert."""
    g = torch.Generator().manual_seed(6)
    states = torch.randn(41, 2, dtype=F64, generator=g)
    bang_bang = torch.where(states[:-1, :1] > 0, 1.0, -1.0).to(F64)
    constant = torch.full((40, 1), 0.3, dtype=F64)
    found = saturation([Trajectory(states, torch.cat([bang_bang, constant], -1))])
    relay, steady = found.channels
    assert relay.lower.fraction + relay.upper.fraction == 1 and relay.upper.distinct_others == 1
    assert steady.lower.fraction == steady.upper.fraction == 1 and steady.upper.distinct_others == 0
    assert not found.found and not found.censored[0].any()
    zero = saturation([Trajectory(states, torch.zeros(40, 2, dtype=F64))])
    assert not zero.found and not zero.censored[0].any()


def test_a_trajectory_of_two_steps_is_not_saturated() -> None:
    trajectory = Trajectory(torch.zeros(3, 2, dtype=F64), torch.tensor([[1.0], [-1.0]], dtype=F64))
    found = saturation([trajectory])
    assert not found.found and found.censored[0].shape == (2,)


def test_policy_pairs_pair_each_state_with_the_action_delay_steps_later_without_censored_ones() -> None:
    states = torch.arange(6, dtype=F64).reshape(6, 1)
    censored = torch.tensor([False, False, True, False, False])
    trajectories = [Trajectory(states, 10 * states[:-1], censored), Trajectory(states[:2], 10 * states[:1])]
    (pairs,) = policy_pairs(trajectories, 1)  # the second has no pair one step apart
    kept = ~pairs.censored
    assert pairs.states[:-1][kept].flatten().tolist() == [0.0, 2.0, 3.0]
    assert pairs.actions[kept].flatten().tolist() == [10.0, 30.0, 40.0]
    X, U = torch.tensor([[0.0], [2.0], [3.0]], dtype=F64), torch.tensor([[10.0], [30.0], [40.0]], dtype=F64)
    assert torch.allclose(behaviour_cloning([pairs]), torch.linalg.lstsq(X, U).solution.mT)
    assert policy_pairs(trajectories, 5) == []


# Action delay.


@pytest.mark.parametrize(
    "system, delay, action_noise",
    [
        (cart_pole(), 1, 0.0),
        (cart_pole(), 2, 0.1),
        (double_integrator(), 1, 0.0),
        (double_integrator(), 2, 0.1),
        (mass_spring_chain(), 2, 0.1),
        (batch_reactor(), 1, 0.1),
        (dc_motor(), 2, 0.0),
    ],
    ids=lambda value: value.name if isinstance(value, TextbookSystem) else str(value),
)
def test_a_late_expert_is_found_with_its_delay(
    system: TextbookSystem, delay: int, action_noise: float
) -> None:
    trajectories = demonstrations(system, seed=delay, action_noise=action_noise, delay=delay)
    found = expert_delay(trajectories)
    assert found.found and found.delay == delay and found.code == "delayed_expert"
    r = found.relative_residuals
    assert r[delay] == min(r) and r[0] - r[delay] >= 0.02
    assert f"{delay} steps late" in found.message or f"{delay} step late" in found.message


def test_cloning_the_shifted_pairs_recovers_a_late_experts_gain() -> None:
    system = cart_pole()
    trajectories = demonstrations(system, action_noise=0.0, delay=2)
    K = system.expert_gain()
    assert relative_error(behaviour_cloning(policy_pairs(trajectories, 2)), K) < 1e-8
    assert relative_error(behaviour_cloning(trajectories), K) > 0.05


@pytest.mark.parametrize("action_noise", [0.0, 0.1, 0.5])
@pytest.mark.parametrize(
    "system",
    [cart_pole(), dc_motor(), double_integrator(), mass_spring_chain(), batch_reactor()],
    ids=lambda s: s.name,
)
def test_an_expert_that_acts_on_the_current_state_is_not_flagged(
    system: TextbookSystem, action_noise: float
) -> None:
    found = expert_delay(demonstrations(system, seed=int(10 * action_noise), action_noise=action_noise))
    assert found.conclusive and not found.found and found.delay == 0
    assert found.standard_errors[0] < 3
    assert "no sign of a late expert" in found.message


def test_too_few_steps_or_zero_actions_give_no_delay() -> None:
    short = expert_delay([Trajectory(torch.zeros(3, 2, dtype=F64), torch.ones(2, 1, dtype=F64))])
    assert not short.conclusive and not short.found and short.relative_residuals == ()
    assert "cannot tell" in short.message
    g = torch.Generator().manual_seed(7)
    still = [Trajectory(torch.randn(61, 2, dtype=F64, generator=g), torch.zeros(60, 1, dtype=F64))] * 2
    zero = expert_delay(still)
    assert zero.conclusive and not zero.found and zero.relative_residuals == (0.0,) * 4
    with pytest.raises(ArgumentError):
        expert_delay(still, max_delay=0)


# Measurement noise.


@pytest.mark.parametrize("acts_on_record", [False, True], ids=["sees the true state", "sees the record"])
@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize(
    "system", [cart_pole(), batch_reactor(), dc_motor(), double_integrator()], ids=lambda s: s.name
)
def test_states_recorded_with_noise_are_found(
    system: TextbookSystem, seed: int, acts_on_record: bool
) -> None:
    trajectories = demonstrations(system, seed=seed, state_noise=0.05, acts_on_record=acts_on_record)
    found = measurement_noise(trajectories)
    assert found.found and found.conclusive and found.code == "noisy_states"
    f = found.figures
    assert f is not None and f.standard_errors > 5 and f.relative_difference > 0.05
    assert f.residual_autocorrelation < -0.15
    assert "measurement noise" in found.message


@pytest.mark.parametrize(
    "system", [dc_motor(), double_integrator(), mass_spring_chain()], ids=lambda s: s.name
)
def test_the_instrumental_estimate_is_nearer_the_truth_and_the_noise_is_measured(
    system: TextbookSystem,
) -> None:
    """With 0.05 measurement noise on every state, least squares is biased and the instrumental
    estimate less so (where the instruments are strong: not the cart-pole's, whose estimate is
    imprecise along its fast mode); the noise's RMS is read off the residuals' autocovariance."""
    found = measurement_noise(demonstrations(system, count=24, seed=8, state_noise=0.05))
    f = found.figures
    assert f is not None
    truth = torch.cat([system.A, system.B], -1)
    ls_error = float((torch.cat([f.A_least_squares, f.B_least_squares], -1) - truth).norm())
    iv_error = float((torch.cat([f.A_instrumental, f.B_instrumental], -1) - truth).norm())
    assert iv_error < ls_error
    assert f.noise_rms == pytest.approx(0.05, rel=0.2)


@pytest.mark.parametrize("count, horizon", [(1, 60), (2, 30), (8, 60)])
@pytest.mark.parametrize(
    "system",
    [cart_pole(), batch_reactor(), dc_motor(), double_integrator(), mass_spring_chain()],
    ids=lambda s: s.name,
)
def test_clean_states_are_not_flagged_even_from_few_demonstrations(
    system: TextbookSystem, count: int, horizon: int
) -> None:
    """Only process noise: least squares is consistent, and the difference is sampling noise (the
    largest seen over 100 other seeds of each of these cases: 3.6 standard errors, against 5)."""
    for seed in range(2):
        found = measurement_noise(demonstrations(system, count=count, horizon=horizon, seed=seed))
        assert not found.found
        if found.figures is not None:
            assert found.figures.standard_errors < 4 and found.figures.noise_rms < 0.02


@pytest.mark.parametrize("system", [dc_motor(), double_integrator(), batch_reactor()], ids=lambda s: s.name)
def test_clean_states_with_strong_instruments_are_a_conclusive_no(system: TextbookSystem) -> None:
    found = measurement_noise(demonstrations(system, seed=9))
    assert found.conclusive and not found.found
    assert "no sign of measurement noise" in found.message


def test_weak_instruments_turn_an_absent_finding_into_cannot_tell() -> None:
    """The cart-pole's fast closed-loop mode is mostly the last step's process noise, which no
    earlier state predicts: without a significant difference that is no evidence either way."""
    found = measurement_noise(demonstrations(cart_pole(), seed=10))
    assert found.figures is not None and found.figures.instrument_strength < 10
    assert not found.found and not found.conclusive and "cannot tell" in found.message


def test_too_few_steps_or_zero_actions_give_no_finding() -> None:
    g = torch.Generator().manual_seed(11)
    short = measurement_noise(
        [Trajectory(torch.randn(3, 2, dtype=F64, generator=g), torch.ones(2, 1, dtype=F64))]
    )
    assert short.figures is None and short.samples == 1
    assert not short.found and not short.conclusive and "cannot tell" in short.message
    # The closed loop's states with its actions recorded as zero: x' = (A + B K) x + w, clean.
    closed_loop = demonstrations(double_integrator(), seed=11, action_noise=0.0)
    unforced = measurement_noise([Trajectory(t.states, torch.zeros_like(t.actions)) for t in closed_loop])
    assert unforced.conclusive and not unforced.found


def test_the_detectors_are_pure_and_deterministic() -> None:
    trajectories = demonstrations(dc_motor(), count=4, seed=12, state_noise=0.05, delay=1)
    copies = [Trajectory(t.states.clone(), t.actions.clone()) for t in trajectories]
    for detector in (saturation, expert_delay, measurement_noise):
        assert detector(trajectories).message == detector(copies).message
    for t, copy in zip(trajectories, copies, strict=True):
        assert torch.equal(t.states, copy.states) and torch.equal(t.actions, copy.actions)
