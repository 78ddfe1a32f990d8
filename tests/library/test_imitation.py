"""The imitation-learning engine on small synthetic experts."""

import pytest
import torch
from pydantic import ValidationError

from robustlqr.errors import InfeasibleError
from robustlqr.imitation import (
    FitError,
    FitSpec,
    SpecError,
    Trajectory,
    demonstrations,
    fit,
    synthetic_expert,
)
from robustlqr.imitation.data import TrajectoryBatch
from robustlqr.params import LAYER_FUNCTIONS


@pytest.fixture(scope="module")
def expert():
    system = synthetic_expert(2, 1, seed=3, D_range=(20.0, 40.0))
    trajectories = demonstrations(system, 24, 12, torch.Generator().manual_seed(0))
    return system, trajectories


def known_of(system, *names):
    values = {"A_bar": system.A_bar, "B_bar": system.B_bar, "D": system.D, "Q": system.Q, "R": system.R}
    known = {name: values[name].tolist() for name in names if name in values}
    return known | ({"sigma": system.sigma} if "sigma" in names else {})


@pytest.mark.parametrize("layer", ["robust", "lmi", "dare", "finite_horizon"])
@pytest.mark.parametrize("loss", ["trajectory", "action"])
def test_a_fit_lowers_the_training_loss(expert, layer, loss):
    system, trajectories = expert
    known = known_of(system, "D", "sigma", "Q", "R") if layer == "robust" else known_of(system, "Q", "R")
    init = {"A_bar": (0.8 * system.A_bar).tolist(), "B_bar": (1.3 * system.B_bar).tolist()}
    spec = FitSpec(
        layer=layer,
        learn=["A_bar", "B_bar"],
        known=known,
        init=init,
        loss=loss,
        iterations=8,
        batch_size=64,
        optimizer={"name": "adam", "lr": 0.02},
    )
    result = fit(spec, trajectories)
    losses = [report.train_loss for report in result.history]
    assert len(losses) == 8 and losses[-1] < losses[0]
    assert all(torch.isfinite(v).all() for v in result.parameters.values())
    assert torch.isfinite(result.K).all() and result.K.shape == (1, 2)
    assert result.spectral_radius < 1


def test_learning_D_alone_moves_it_towards_the_truth():
    """The notes' setup (n = m = 3, D* in [8, 20], start 50 I, action loss). D is only weakly
    identified: on other seeds one diagonal entry drifts off while K still converges to K*."""
    system = synthetic_expert(3, 3, seed=1, D_range=(8.0, 20.0))
    trajectories = demonstrations(system, 32, 12, torch.Generator().manual_seed(0))
    spec = FitSpec(
        layer="robust",
        learn=["D"],
        known=known_of(system, "A_bar", "B_bar", "sigma", "Q", "R"),
        init={"D": (50.0 * torch.eye(6, dtype=torch.float64)).tolist()},
        D_structure="diagonal",
        loss="action",
        iterations=20,
        optimizer={"name": "rmsprop", "lr": 0.05},
    )
    result = fit(spec, trajectories, ground_truth=system)
    first, last = result.history[0].model_losses, result.history[-1].model_losses
    assert last["D"] < 0.5 * first["D"]
    assert last["K"] < 0.5 * first["K"]
    assert result.validation_cost is not None and result.worst_case_cost is not None


def test_same_spec_and_seed_give_the_same_gain(expert):
    system, trajectories = expert
    spec = FitSpec(
        layer="dare", learn=["A_bar", "B_bar"], known=known_of(system, "Q", "R"), iterations=5, seed=7
    )
    first, again = fit(spec, trajectories), fit(spec, trajectories)
    assert torch.equal(first.K, again.K)
    assert [h.train_loss for h in first.history] == [h.train_loss for h in again.history]
    # The seed draws the validation split and the minibatches, so the training curve changes;
    # the gain need not (here the first iteration's gain is the best under either seed).
    other = fit(spec.model_copy(update={"seed": 8}), trajectories)
    assert [h.train_loss for h in other.history] != [h.train_loss for h in first.history]


def test_the_callback_stops_the_fit_within_one_iteration(expert):
    system, trajectories = expert
    seen = []

    def stop_at_three(report):
        seen.append(report.iteration)
        return report.iteration == 3

    spec = FitSpec(layer="dare", learn=["A_bar", "B_bar"], known=known_of(system, "Q", "R"), iterations=50)
    result = fit(spec, trajectories, callback=stop_at_three)
    assert seen == [1, 2, 3] and result.stopped and result.iterations == 3 and len(result.history) == 3


def _failing_steps(monkeypatch, failing):
    """Make the layer raise InfeasibleError at the parameters of the iterates whose 1-based
    count is in `failing` (the iterates counted in the order the layer first meets them), as an
    infeasible problem does, however often it is solved."""
    seen: list[bytes] = []

    def failing_some(solve):
        def fail_some(values, **kwargs):
            iterate = b"".join(values[name].detach().numpy().tobytes() for name in sorted(values))
            if iterate not in seen:
                seen.append(iterate)
            if failing(seen.index(iterate) + 1):
                raise InfeasibleError("simulated infeasible step")
            return solve(values, **kwargs)

        return fail_some

    for layer, solve in list(LAYER_FUNCTIONS.items()):
        monkeypatch.setitem(LAYER_FUNCTIONS, layer, failing_some(solve))


def test_a_failing_step_is_retaken_smaller(expert, monkeypatch):
    system, trajectories = expert
    _failing_steps(monkeypatch, lambda count: count == 2)
    spec = FitSpec(
        layer="robust", learn=["D"], known=known_of(system, "A_bar", "B_bar", "sigma", "Q", "R"), iterations=4
    )
    result = fit(spec, trajectories)
    assert len(result.history) == 4 and all(torch.isfinite(v).all() for v in result.parameters.values())
    assert (result.steps_shortened, result.steps_rejected) == (1, 0)


def test_a_step_that_keeps_failing_is_rejected_and_the_fit_goes_on(expert, monkeypatch):
    """After max_step_retries smaller tries, the fit stays at the last parameters the layer
    solved: it ends, with every iteration reported, instead of failing."""
    system, trajectories = expert
    retries = 2
    # Iteration 2's forward pass and its retries fail; the pass at the last good parameters works.
    _failing_steps(monkeypatch, lambda count: 2 <= count <= 2 + retries)
    spec = FitSpec(layer="dare", iterations=5, max_step_retries=retries)
    result = fit(spec, trajectories)
    assert len(result.history) == 5 and result.steps_rejected == 1 and result.steps_shortened == 1
    assert all(torch.isfinite(v).all() for v in result.parameters.values())


def test_an_infeasible_start_fails_with_the_layers_message(expert):
    system, trajectories = expert
    spec = FitSpec(
        layer="robust",
        learn=["D"],
        known=known_of(system, "A_bar", "B_bar", "sigma", "Q", "R"),
        init={"D": (0.01 * torch.eye(3, dtype=torch.float64)).tolist()},
        iterations=3,
    )
    with pytest.raises(FitError, match="iteration 1: .*infeasible"):
        fit(spec, trajectories)


def test_spec_validation(expert):
    system, trajectories = expert
    with pytest.raises(ValidationError, match="both known and learned"):
        FitSpec(learn=["D"], known={"D": system.D.tolist()})
    with pytest.raises(ValidationError):
        FitSpec(layer="unknown")
    with pytest.raises(ValidationError, match="NaN"):
        FitSpec(learn=["A_bar"], init={"A_bar": [[float("nan")]]})
    with pytest.raises(ValidationError):
        FitSpec(iterations=10**6)
    spec = FitSpec(layer="robust", learn=["D"], known={"A_bar": [[0.5]], "B_bar": [[1.0]], "sigma": 0.1})
    with pytest.raises(SpecError, match="known.A_bar") as error:
        fit(spec, trajectories)
    assert error.value.field == "known.A_bar"
    for layer, learn in (("robust", ["sigma"]), ("dare", ["D"]), ("dare", ["D", "sigma"])):
        with pytest.raises(SpecError, match="does not depend on") as error:
            fit(FitSpec(layer=layer, learn=learn), trajectories)
        assert error.value.field == "learn"
    # What is neither known nor learned comes from the identification (sigma here).
    identified = FitSpec(layer="robust", learn=["D"], known=known_of(system, "A_bar", "B_bar"), iterations=1)
    result = fit(identified, trajectories)
    assert float(result.parameters["sigma"]) == pytest.approx(float(result.identification.sigma_hat))


def test_a_minibatch_cut_from_the_padded_training_batch_is_the_batch_of_its_trajectories():
    lengths = [5, 9, 3, 9, 1]
    generator = torch.Generator().manual_seed(4)
    trajectories = [
        Trajectory(
            torch.randn(t + 1, 2, dtype=torch.float64, generator=generator),
            torch.randn(t, 1, dtype=torch.float64, generator=generator),
            censored=torch.rand(t, generator=generator) < 0.3,
        )
        for t in lengths
    ]
    whole = TrajectoryBatch.of(trajectories)
    for chosen in ([2, 4], [0, 2], [3, 1, 0], [4]):
        cut, made = whole.rows(chosen), TrajectoryBatch.of([trajectories[i] for i in chosen])
        for name in ("states", "actions", "step_mask", "action_mask"):
            assert torch.equal(getattr(cut, name), getattr(made, name)), (chosen, name)


@pytest.mark.parametrize(
    ("known", "message"),
    [
        (
            {"A_bar": [[1.0, 2.0], [1.0]]},
            "known.A_bar: A_bar is not a numeric array: its rows have different lengths",
        ),
        ({"sigma": [[0.1]]}, "known.sigma: sigma must be a number"),
        (
            {"A_bar": [[1e308, 0.0], [0.0, 1.0]]},
            "known.A_bar: numbers up to 1e+100 in magnitude are accepted",
        ),
    ],
)
def test_a_given_value_that_cannot_be_used_is_said_once_in_words(known, message):
    with pytest.raises(SpecError) as refused:
        FitSpec(learn=["B_bar"], known=known).check_dimensions(2, 1)
    assert str(refused.value).startswith(message) and refused.value.field == next(iter(known)).join(
        ["known.", ""]
    )


def test_float32_demonstrations_are_fitted_as_float64(expert):
    system, trajectories = expert
    single = [Trajectory(t.states.float(), t.actions.float()) for t in trajectories]
    spec = FitSpec(layer="dare", iterations=2)
    assert torch.equal(
        fit(spec, single).K,
        fit(
            spec, [Trajectory(t.states.float().double(), t.actions.float().double()) for t in trajectories]
        ).K,
    )
