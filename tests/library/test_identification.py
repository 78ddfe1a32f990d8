"""Identification from demonstrations, the engine's internal units, and fits on textbook systems
with an LQR expert (the data a user has, not the paper's synthetic draws)."""

import pytest
import torch

from robustlqr import F64
from robustlqr.experiments.systems import (
    cart_pole,
    double_integrator,
    expert_demonstrations,
    mass_spring_chain,
    scaled,
)
from robustlqr.imitation import FitSpec, fit
from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.identify import identify
from robustlqr.imitation.scaling import ScaleError, Scaling


def in_set(A, B, identification) -> bool:
    """Whether [A, B] lies in {X : (X - X_hat) D_hat (X - X_hat)^T <= I}."""
    E = torch.cat([A - identification.A_hat, B - identification.B_hat], dim=-1)
    return bool(torch.linalg.eigvalsh(E @ identification.D_hat @ E.mT)[-1] <= 1)


def test_least_squares_recovers_the_model_and_the_noise():
    system = double_integrator()
    identification = identify(expert_demonstrations(system, count=64, process_noise=0.05))
    assert torch.allclose(identification.A_hat, system.A, atol=0.02)
    assert torch.allclose(identification.B_hat, system.B, atol=0.02)
    assert float(identification.sigma_hat) == pytest.approx(0.05, rel=0.05)
    assert identification.identifiable and identification.rank == 3 and identification.samples == 64 * 60


def test_the_confidence_set_holds_the_true_model_at_least_as_often_as_stated():
    """The matrix set is an outer approximation of the chi-square ellipsoid, so its coverage is
    at least the confidence level; measured over 200 small independent datasets."""
    system = double_integrator()
    hits = [
        in_set(system.A, system.B, identify(expert_demonstrations(system, 4, 20, seed=seed), 0.9))
        for seed in range(200)
    ]
    assert sum(hits) / len(hits) >= 0.9


def test_noiseless_closed_loop_data_are_detected_as_not_identifying_the_model():
    system = cart_pole()
    identification = identify(expert_demonstrations(system, action_noise=0.0))
    assert identification.rank == system.n and not identification.identifiable
    assert torch.isfinite(identification.D_hat).all()
    assert torch.linalg.eigvalsh(identification.D_hat)[0] > 0


def test_internal_units_are_an_exact_change_of_coordinates():
    system = mass_spring_chain()
    trajectories = scaled(expert_demonstrations(system, count=4), 37.0)
    scaling = Scaling.of(trajectories)
    n, m = system.n, system.m
    g = torch.Generator().manual_seed(0)
    values = {
        "A_bar": system.A,
        "B_bar": system.B,
        "Q": torch.eye(n, dtype=F64),
        "R": 2 * torch.eye(m, dtype=F64),
        "D": torch.diag(torch.rand(n + m, dtype=F64, generator=g) + 1),
        "sigma": torch.tensor(0.3, dtype=F64),
        "K": torch.randn(m, n, dtype=F64, generator=g),
    }
    for name, value in values.items():
        back = scaling.to_user(name, scaling.to_internal(name, value, n), n)
        assert torch.allclose(back, value, rtol=1e-12), name
    # A model on the set's edge in the user's units is on its edge in internal units too.
    delta = torch.randn(n, n + m, dtype=F64, generator=g)
    D = values["D"]
    delta = delta / torch.linalg.eigvalsh(delta @ D @ delta.mT)[-1].sqrt()
    internal = torch.cat([delta[:, :n], scaling.to_internal("B_bar", delta[:, n:], n)], dim=-1)
    edge = torch.linalg.eigvalsh(internal @ scaling.to_internal("D", D, n) @ internal.mT)[-1]
    assert float(edge) == pytest.approx(1.0, rel=1e-10)


def codes(result) -> set[str]:
    return {warning.code for warning in result.warnings}


def worse_action_error(result) -> bool:
    """Whether a warning says another candidate has a clearly lower held-out action error."""
    return any(
        w.code == "worse_than_candidate" and w.message.startswith("on the held-out action error")
        for w in result.warnings
    )


def stationary_cost_ratio(system, K) -> float:
    return system.cost(K) / system.cost(system.expert_gain())


# The robust layer's minimal spec on the cart-pole and the chain (20-35 s each here) is in the
# textbook-systems experiment (`rlqr experiment systems`, experiments/RESULTS.md), beside the rest.
MINIMAL_SPEC_CASES = [
    *((system, "dare", 1.10) for system in (double_integrator(), cart_pole(), mass_spring_chain())),
    (double_integrator(), "robust", 1.25),
]


CASE_IDS = [f"{system.name}-{layer}" for system, layer, _ in MINIMAL_SPEC_CASES]


@pytest.mark.parametrize("system, layer, ceiling", MINIMAL_SPEC_CASES, ids=CASE_IDS)
def test_the_minimal_spec_learns_a_gain_as_good_as_the_experts(system, layer, ceiling):
    result = fit(FitSpec(layer=layer), expert_demonstrations(system))
    assert stationary_cost_ratio(system, result.K) <= ceiling
    assert result.spectral_radius < 1 and not worse_action_error(result)
    if layer == "robust":
        assert result.uncertainty_radius is not None and result.relative_uncertainty_radius > 0


@pytest.mark.parametrize("layer", ["dare", "robust"])
def test_the_units_of_the_data_do_not_change_the_gain(layer):
    system = double_integrator()
    trajectories = expert_demonstrations(system)
    K = fit(FitSpec(layer=layer, iterations=60), trajectories).K
    for factor in (1000.0, 0.001):
        other = fit(FitSpec(layer=layer, iterations=60), scaled(trajectories, factor))
        assert float((other.K - K).norm() / K.norm()) < 0.01, factor
        assert float(other.identification.sigma_hat) == pytest.approx(
            factor * float(fit(FitSpec(layer=layer, iterations=0), trajectories).identification.sigma_hat),
            rel=1e-6,
        )


@pytest.mark.parametrize("layer, ceiling", [("dare", 1.10), ("robust", 1.25)])
def test_a_cart_pole_in_millimetres_and_degrees(layer, ceiling):
    """Units that differ between coordinates: Q = I in them is not the expert's cost, so the
    identified model's LQR gain is far from the expert's; the fit still learns the expert's."""
    system = cart_pole()
    unit = torch.tensor([1000.0, 1000.0, 57.2958, 57.2958], dtype=F64)  # mm, mm/s, deg, deg/s
    odd = [Trajectory(t.states * unit, t.actions) for t in expert_demonstrations(system)]
    result = fit(FitSpec(layer=layer), odd)
    assert result.baselines["identified_lqr"].action_error > 1
    assert stationary_cost_ratio(system, result.K * unit) <= ceiling


def test_noiseless_closed_loop_data_give_the_experts_gain_and_say_what_was_not_identified():
    system = cart_pole()
    result = fit(FitSpec(layer="dare"), expert_demonstrations(system, action_noise=0.0))
    assert stationary_cost_ratio(system, result.K) < 1.01
    assert "not_identifiable" in codes(result)
    assert result.identification.rank == system.n and not result.identification.identifiable


def test_data_that_float64_cannot_square_are_refused_with_a_message():
    trajectories = expert_demonstrations(double_integrator(), count=2)
    with pytest.raises(ScaleError, match="cannot square"):
        fit(FitSpec(layer="dare"), scaled(trajectories, 1e200))
    with pytest.raises(ScaleError, match="cannot square"):
        fit(FitSpec(layer="dare"), scaled(trajectories, 1e-200))
    still = [Trajectory(t.states, torch.zeros_like(t.actions)) for t in trajectories]
    with pytest.raises(ScaleError, match="actions are all zero"):
        fit(FitSpec(layer="dare"), still)


def test_a_useless_gain_is_not_a_silent_success():
    system = double_integrator()
    trajectories = expert_demonstrations(system)
    wrong = {"A_bar": system.A.tolist(), "B_bar": (-system.B).tolist()}
    result = fit(FitSpec(layer="dare", known=wrong), trajectories)
    assert worse_action_error(result) and "destabilises_identified_model" in codes(result)
    assert result.robustness.recommended != "learned"
    stuck = fit(FitSpec(layer="dare", iterations=3, optimizer={"lr": 1e-13}), trajectories)
    assert "gain_unmoved" in codes(stuck)
    good = fit(FitSpec(layer="dare"), trajectories)
    assert not worse_action_error(good) and "destabilises_identified_model" not in codes(good)
    assert good.action_error <= 1.05 * good.baselines["behaviour_cloning"].action_error


@pytest.mark.parametrize("layer", ["dare", "robust"])
def test_data_too_thin_to_identify_anything_still_give_a_gain_and_say_so(layer):
    """One step (fewer steps than n + m), and a state that never varies."""
    one_step = [
        Trajectory(torch.tensor([[1.0, 0.0], [0.9, 0.1]], dtype=F64), torch.tensor([[0.5]], dtype=F64))
    ]
    states = torch.stack([torch.tensor([float(i), 0.0], dtype=F64) for i in range(6)])
    constant = [Trajectory(states, torch.ones(5, 1, dtype=F64))]
    for trajectories in (one_step, constant):
        result = fit(FitSpec(layer=layer, iterations=5), trajectories)
        assert torch.isfinite(result.K).all() and result.spectral_radius < 1
        assert not result.identification.identifiable
        assert "not_identifiable" in codes(result)
