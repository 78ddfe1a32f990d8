"""Fits trained side by side (`fit_group`): each one's outcome is the one it has alone."""

import pytest
import torch

from robustlqr.errors import ArgumentError, InfeasibleError
from robustlqr.imitation import (
    FitError,
    FitSpec,
    demonstrations,
    engine,
    fit,
    fit_group,
    group_key,
    synthetic_expert,
)
from robustlqr.imitation.cohort import Cohort
from robustlqr.params import LAYER_FUNCTIONS


@pytest.fixture(scope="module")
def expert():
    system = synthetic_expert(2, 1, seed=3, D_range=(20.0, 40.0))
    trajectories = demonstrations(system, 24, 12, torch.Generator().manual_seed(0))
    return system, trajectories


def assert_same(alone, together):
    """The same outcome to the last bit: gain, parameters, history, best iterate, certificate,
    every candidate's figures and the recommendation."""
    assert torch.equal(alone.K, together.K)
    assert all(torch.equal(alone.parameters[k], together.parameters[k]) for k in alone.parameters)
    assert [r.as_dict() for r in alone.history] == [r.as_dict() for r in together.history]
    assert alone.best_iteration == together.best_iteration
    assert alone.worst_case_cost == together.worst_case_cost
    assert (alone.steps_shortened, alone.steps_rejected) == (
        together.steps_shortened,
        together.steps_rejected,
    )
    assert _figures(alone.robustness.as_dict()) == _figures(together.robustness.as_dict())
    assert [w.as_dict() for w in alone.warnings] == [w.as_dict() for w in together.warnings]


def _figures(record):
    """Every number of a record, in order (its strings and flags compared as they are)."""
    if isinstance(record, dict):
        return [x for key in sorted(record) for x in _figures(record[key])]
    if isinstance(record, list):
        return [x for item in record for x in _figures(item)]
    return [record]


SWEEPS = {
    "dare: learning rates, seeds, lengths and optimizers": [
        FitSpec(layer="dare", iterations=12, seed=0),
        FitSpec(layer="dare", iterations=7, seed=1, optimizer={"name": "adam", "lr": 0.05}),
        FitSpec(layer="dare", iterations=12, seed=2, optimizer={"name": "sgd", "lr": 0.01, "momentum": 0.5}),
    ],
    "robust, the identified set learned": [
        FitSpec(layer="robust", iterations=6, seed=0),
        FitSpec(layer="robust", iterations=6, seed=0, optimizer={"name": "adam", "lr": 0.003}),
        FitSpec(layer="robust", iterations=4, seed=5),
        FitSpec(layer="robust", iterations=5, seed=1, loss="action", D_structure="full"),
    ],
}


@pytest.mark.parametrize("specs", SWEEPS.values(), ids=SWEEPS.keys())
def test_each_fit_of_a_group_is_the_fit_it_would_be_alone(expert, specs):
    _, trajectories = expert
    together = fit_group(specs, trajectories)
    for spec, outcome in zip(specs, together, strict=True):
        assert_same(fit(spec, trajectories), outcome)


def test_fits_ending_together_are_judged_together_each_as_alone(expert):
    # Two learning rates on each of two seeds (two minibatch orders), ending at once: each seed's
    # learned gains are judged in one stacked comparison, and all four validation costs in one
    # run of the truth. Started away from the identified model, so that the four gains differ.
    system, trajectories = expert
    start = {"A_bar": [[0.5, 0.0], [0.0, 0.5]]}
    specs = [
        FitSpec(layer="dare", iterations=15, seed=seed, init=start, optimizer={"name": "adam", "lr": lr})
        for seed in (0, 1)
        for lr in (0.01, 0.1)
    ]
    together = fit_group(specs, trajectories, ground_truth=system)
    for spec, outcome in zip(specs, together, strict=True):
        alone = fit(spec, trajectories, ground_truth=system)
        assert_same(alone, outcome)
        assert abs(alone.validation_cost - outcome.validation_cost) <= 1e-10 * alone.validation_cost
    assert len({outcome.validation_cost for outcome in together}) == len(specs)  # four gains, four costs


@pytest.mark.parametrize(
    "optimizer",
    [{"name": "adam"}, {"name": "sgd", "momentum": 0.5}, {"name": "rmsprop", "momentum": 0.3}],
    ids=["adam", "sgd", "rmsprop"],
)
def test_a_cohort_steps_each_fit_at_its_own_rate_and_lets_the_ones_that_diverge_back_off(
    expert, optimizer, monkeypatch
):
    # One optimizer over the stacked parameters, each row at its fit's own rate and step count:
    # equal to each fit's own optimizer, to rounding. The largest rates diverge and back off, at
    # different iterations; those fits leave the cohort for their back-off and join it again
    # with fresh optimizer state, so every iteration is one cohort of all the fits. (At a rate
    # of 3, RMSprop's second step lands where the DARE solve passes or fails by the last bit of
    # A: there rounding decides, alone as in a group.)
    system, trajectories = expert
    start = {"A_bar": [[0.5, 0.0], [0.0, 0.5]]}
    specs = [
        FitSpec(layer="dare", iterations=12, seed=seed, init=start, optimizer=optimizer | {"lr": lr})
        for seed in (0, 1)
        for lr in (0.003, 0.03, 0.3, 1.0)
    ]
    iterations = []
    each_iteration = engine._iteration
    monkeypatch.setattr(
        engine,
        "_iteration",
        lambda cohorts, alone: (
            iterations.append(([len(c.runs) for c in cohorts], alone)) or each_iteration(cohorts, alone)
        ),
    )
    together = fit_group(specs, trajectories, ground_truth=system)
    assert iterations == [([len(specs)], [])] * 12
    assert any(outcome.backoffs for outcome in together)
    for spec, outcome in zip(specs, together, strict=True):
        alone = fit(spec, trajectories, ground_truth=system)
        assert_same(alone, outcome)
        assert [b.iteration for b in alone.backoffs] == [b.iteration for b in outcome.backoffs]
    if optimizer["name"] == "adam":  # step counts that differ share the cohort
        assert len({tuple(b.iteration for b in outcome.backoffs) for outcome in together}) > 2


def test_a_robust_cohort_learning_its_set_keeps_each_fits_warm_starts(expert, monkeypatch):
    # The robust layer's solutions are stacked, split and re-stacked with the cohort (its warm
    # starts, with Newton's factors): each fit still equals its own run.
    _, trajectories = expert
    specs = [
        FitSpec(
            layer="robust",
            iterations=6,
            seed=seed,
            learn=["A_bar", "B_bar", "D"],
            optimizer={"name": "adam", "lr": lr},
        )
        for seed in (0, 1)
        for lr in (0.001, 0.01)
    ]
    stepped = []
    end = Cohort.end
    monkeypatch.setattr(Cohort, "end", lambda cohort: stepped.append(len(cohort.runs)) or end(cohort))
    together = fit_group(specs, trajectories)
    assert max(stepped) == len(specs)
    for spec, outcome in zip(specs, together, strict=True):
        assert_same(fit(spec, trajectories), outcome)


def test_robust_fits_backing_off_in_their_cohort_are_each_as_alone(expert):
    # A back-off is made in place in the cohort: the fit's row goes back to its best iterate
    # and starts the layer's next solve cold, as it does alone.
    system, trajectories = expert
    start = {"A_bar": [[0.5, 0.0], [0.0, 0.5]]}
    specs = [
        FitSpec(
            layer="robust",
            iterations=10,
            seed=seed,
            init=start,
            learn=["A_bar", "B_bar", "D"],
            optimizer={"name": "adam", "lr": lr},
        )
        for seed, lr in ((0, 0.03), (0, 1.0), (1, 1.0))
    ]
    together = fit_group(specs, trajectories, ground_truth=system)
    assert sum(len(outcome.backoffs) for outcome in together) >= 3
    for spec, outcome in zip(specs, together, strict=True):
        alone = fit(spec, trajectories, ground_truth=system)
        assert_same(alone, outcome)
        assert [b.iteration for b in alone.backoffs] == [b.iteration for b in outcome.backoffs]


def _failing(monkeypatch, fails):
    """The layer raises InfeasibleError on the training passes (those with gradients) for which
    fails(count, stacked, values) is true: count the 1-based number of such passes so far,
    stacked whether the call solves several fits (every call has a batch dimension)."""
    calls = {"count": 0}

    def failing_some(solve):
        def fail_some(values, **kwargs):
            if torch.is_grad_enabled():
                calls["count"] += 1
                if fails(calls["count"], len(values["A_bar"]) > 1, values):
                    raise InfeasibleError("simulated infeasible step")
            return solve(values, **kwargs)

        return fail_some

    for layer, solve in list(LAYER_FUNCTIONS.items()):
        monkeypatch.setitem(LAYER_FUNCTIONS, layer, failing_some(solve))


def test_a_stacked_call_that_fails_has_each_fit_try_alone(expert, monkeypatch):
    _, trajectories = expert
    specs = [FitSpec(layer="dare", iterations=5, seed=seed) for seed in range(3)]
    alone = [fit(spec, trajectories) for spec in specs]
    _failing(monkeypatch, lambda count, stacked, _: stacked and count == 2)
    for a, b in zip(alone, fit_group(specs, trajectories), strict=True):
        assert_same(a, b)


def test_a_step_failing_for_one_fit_is_retaken_by_that_fit_only(expert, monkeypatch):
    system, trajectories = expert
    Q = system.Q.tolist()
    specs = [
        FitSpec(layer="dare", iterations=5, seed=0, known={"Q": Q}),
        FitSpec(layer="dare", iterations=5, seed=0, known={"Q": (2 * system.Q).tolist()}),
    ]

    failed_alone = []

    def second_fits_third_step(count, stacked, values):
        """From the third pass, the group's call fails; the second fit's own first try then fails
        once more, so that it retakes its step smaller."""
        if count < 3 or not bool((values["Q"][..., 0, 0] > 1.5 * system.Q[0, 0]).any()):
            return False
        if stacked:
            return True
        failed_alone.append(count)
        return len(failed_alone) == 1

    _failing(monkeypatch, second_fits_third_step)
    first, second = fit_group(specs, trajectories)
    assert (first.steps_shortened, first.steps_rejected) == (0, 0)
    assert second.steps_shortened >= 1 and len(second.history) == 5
    monkeypatch.undo()
    assert_same(fit(specs[0], trajectories), first)


def test_a_fit_that_cannot_start_fails_alone(expert):
    system, trajectories = expert
    known = {name: getattr(system, name).tolist() for name in ("A_bar", "B_bar", "Q", "R")}
    infeasible = (0.01 * torch.eye(3, dtype=torch.float64)).tolist()
    specs = [
        FitSpec(layer="robust", learn=["D"], known=known, init={"D": infeasible}, iterations=3),
        FitSpec(layer="robust", learn=["D"], known=known, iterations=3),
    ]
    failed, fitted = fit_group(specs, trajectories)
    assert isinstance(failed, FitError) and "iteration 1" in str(failed)
    assert_same(fit(specs[1], trajectories), fitted)


def test_a_callback_stops_its_own_fit_only(expert):
    _, trajectories = expert
    specs = [FitSpec(layer="dare", iterations=8, seed=seed) for seed in range(2)]
    stopped, going = fit_group(specs, trajectories, callbacks=[lambda report: report.iteration == 3, None])
    assert stopped.stopped and stopped.iterations == 3
    assert not going.stopped and going.iterations == 8
    assert_same(fit(specs[1], trajectories), going)


def test_specs_that_cannot_share_a_layer_call_are_refused(expert):
    _, trajectories = expert
    specs = [FitSpec(layer="dare"), FitSpec(layer="robust")]
    assert group_key(specs[0]) != group_key(specs[1])
    sweep = FitSpec(
        layer="dare", seed=1, loss="action", learn=["A_bar"], optimizer={"name": "adam", "lr": 0.1}
    )
    assert group_key(sweep) == group_key(specs[0])
    with pytest.raises(ArgumentError, match="cannot share"):
        fit_group(specs, trajectories)


def test_each_outcome_is_handed_over_as_soon_as_its_fit_ends_those_ending_together_at_once(expert):
    _, trajectories = expert
    specs = [FitSpec(layer="dare", iterations=iterations) for iterations in (9, 3, 6, 3)]
    seen = []

    def recorder(i):
        return lambda report: seen.append((i, report.iteration)) and False

    handed = []
    fit_group(
        specs,
        trajectories,
        callbacks=[recorder(i) for i in range(4)],
        on_outcomes=lambda ended: handed.append(([i for i, _ in ended], len(seen))),
    )
    # Fits 1 and 3 end after their third iteration, while the others are still at theirs.
    assert handed == [([1, 3], 4 * 3), ([2], 4 * 3 + 2 * 3), ([0], 4 * 3 + 2 * 3 + 3)]
