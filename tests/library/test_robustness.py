"""The evaluation set, the candidates judged on it, the recommendation, and the fit's recovery
from divergence."""

import math

import pytest
import torch

from robustlqr import F64
from robustlqr.assessment import stationary_cost
from robustlqr.errors import ShapeError
from robustlqr.experiments.systems import cart_pole, dc_motor, double_integrator, expert_demonstrations
from robustlqr.imitation import FitError, FitSpec, SpecError, fit
from robustlqr.imitation.candidates import Candidate, recommend, set_robust_gain
from robustlqr.imitation.evaluation_set import evaluation_set
from robustlqr.imitation.identify import identify
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import ConfidenceSet, RelativeSet
from robustlqr.layers import dare_lqr, robust_lqr


def motor_identification():
    trajectories = expert_demonstrations(dc_motor(), count=8, horizon=40)
    return identify(trajectories), Scaling(1.0, 1.0)


def test_the_relative_sets_ellipsoid_contains_its_box_and_its_samples_lie_in_the_box():
    identification, scaling = motor_identification()
    box = evaluation_set(RelativeSet(kind="relative", A=0.1, B=0.2), identification, scaling)
    mu = torch.cat([box.A_bar, box.B_bar], -1)
    assert box.half_widths is not None
    # Every corner of the box is inside the ellipsoid: (X - mu) D (X - mu)^T <= I.
    signs = torch.randint(0, 2, (500, *mu.shape), generator=torch.Generator().manual_seed(0)) * 2 - 1
    corners = signs.to(F64) * box.half_widths
    largest = torch.linalg.eigvalsh(corners @ box.D @ corners.mT)[:, -1]
    assert float(largest.max()) <= 1 + 1e-12
    A, B = box.sample(300, torch.Generator().manual_seed(1))
    deviation = (torch.cat([A, B], -1) - mu).abs()
    assert bool((deviation <= box.half_widths + 1e-15).all())
    # The widths are the asked-for fractions of the identified entries.
    ratio = box.half_widths[:, :3] / identification.A_hat.abs()
    assert torch.allclose(ratio[identification.A_hat != 0], torch.tensor(0.1, dtype=F64))


def test_a_confidence_set_at_another_confidence_is_the_same_set_scaled():
    identification, scaling = motor_identification()
    at_95 = evaluation_set(ConfidenceSet(), identification, scaling)
    at_50 = evaluation_set(ConfidenceSet(confidence=0.5), identification, scaling)
    ratio = at_95.D / at_50.D
    assert torch.allclose(ratio, ratio[0, 0].expand_as(ratio)) and float(ratio[0, 0]) < 1
    radius = math.sqrt(float(ratio[0, 0]))
    assert at_95.scaled(radius).confidence == pytest.approx(0.5, abs=1e-9)


def test_the_set_robust_gain_is_certified_at_its_own_bound_and_no_draw_costs_more():
    identification, scaling = motor_identification()
    sampled = evaluation_set(ConfidenceSet(confidence=0.5), identification, scaling)
    Q, R, sigma = torch.eye(3, dtype=F64), torch.eye(1, dtype=F64), identification.sigma_hat
    robust = set_robust_gain(sampled, Q, R, sigma)
    assert robust.K is not None and robust.radius == 1.0
    bound = float(robust_lqr(sampled.A_bar, sampled.B_bar, Q, R, sampled.D, sigma).cost)
    A, B = sampled.sample(400, torch.Generator().manual_seed(2))
    costs = stationary_cost(A, B, robust.K, Q, R, sigma)
    assert bool(torch.isfinite(costs).all()) and float(costs.max()) <= bound


def test_a_set_no_gain_is_certifiable_on_gives_the_largest_part_that_is():
    identification, scaling = motor_identification()
    huge = evaluation_set(ConfidenceSet(confidence=0.5), identification, scaling).scaled(400.0)
    Q, R, sigma = torch.eye(3, dtype=F64), torch.eye(1, dtype=F64), identification.sigma_hat
    robust = set_robust_gain(huge, Q, R, sigma)
    assert robust.K is not None and robust.radius is not None and 0 < robust.radius < 1
    robust_lqr(huge.A_bar, huge.B_bar, Q, R, huge.D / robust.radius**2, sigma)  # solvable there


def candidate(name, error, stable=1.0, certified=None, p90=1.0) -> Candidate:
    quantiles = {"p50": p90, "p90": p90 if stable >= 0.9 else None, "max": p90 if stable == 1 else None}
    return Candidate(
        name, torch.zeros(1, 2, dtype=F64), error, certified, None, stable, quantiles, None, None
    )


RULE_CASES = {
    "the learned gain imitates best and is stable": (
        [
            candidate("learned", 0.1),
            candidate("behaviour_cloning", 0.3),
            candidate("set_robust", 0.5, certified=2.0),
        ],
        "balanced",
        "learned",
    ),
    "the learned gain fails on some draws, cloning does not": (
        [
            candidate("learned", 0.1, stable=0.8),
            candidate("behaviour_cloning", 0.12),
            candidate("identified_lqr", 0.9),
        ],
        "balanced",
        "behaviour_cloning",
    ),
    "only the identified model's LQR gain is stable on every draw": (
        [
            candidate("learned", 0.1, stable=0.7),
            candidate("behaviour_cloning", 0.1, stable=0.6),
            candidate("identified_lqr", 0.4),
        ],
        "balanced",
        "identified_lqr",
    ),
    "a tie on action error goes to the certificate": (
        [
            candidate("learned", 0.100),
            candidate("behaviour_cloning", 0.101),
            candidate("set_robust", 0.105, certified=3.0),
        ],
        "balanced",
        "set_robust",
    ),
    "none stable on every draw: the demonstrations lead, not the draws": (
        [candidate("learned", 0.1, stable=0.5), candidate("identified_lqr", 0.2, stable=0.9)],
        "balanced",
        "learned",
    ),
    "none stable on every draw: of the gains that imitate as well, the most stable": (
        [
            candidate("learned", 0.1, stable=0.5),
            candidate("behaviour_cloning", 0.105, stable=0.9),
            candidate("set_robust", 0.5, stable=0.99),
        ],
        "balanced",
        "behaviour_cloning",
    ),
    "stable fractions within the draws' spread are equal: the action error decides": (
        [candidate("learned", 0.07, stable=0.82), candidate("set_robust", 0.72, stable=0.84, certified=2.0)],
        "balanced",
        "learned",
    ),
    "guarantee: the lowest certified cost": (
        [candidate("learned", 0.1, certified=9.0), candidate("set_robust", 0.6, certified=4.0)],
        "guarantee",
        "set_robust",
    ),
    "imitate: the action error alone": (
        [candidate("learned", 0.3), candidate("behaviour_cloning", 0.1, stable=0.2)],
        "imitate",
        "behaviour_cloning",
    ),
    "the expert is a reference, never recommended": (
        [candidate("learned", 0.2), candidate("expert", 0.0, certified=1.0)],
        "guarantee",
        "learned",
    ),
}


@pytest.mark.parametrize("candidates, objective, expected", RULE_CASES.values(), ids=RULE_CASES.keys())
def test_the_recommendation_rule_picks_the_candidate_each_case_is_built_for(candidates, objective, expected):
    name, reason = recommend(candidates, objective, samples=200)
    assert name == expected and reason


def test_a_reason_says_when_an_unstable_candidate_imitates_better_than_the_one_chosen():
    candidates = [candidate("learned", 0.99, stable=0.9), candidate("identified_lqr", 5.948)]
    name, reason = recommend(candidates, "balanced", samples=200)
    assert name == "identified_lqr"
    assert "learned imitates better, 0.99, but is not stable on 10% of the draws" in reason


def test_a_fit_judges_every_candidate_on_the_set_the_spec_names():
    system = double_integrator()
    spec = FitSpec(
        layer="dare", iterations=20, robustness={"set": {"kind": "relative", "A": 0.02, "B": 0.05}}
    )
    result = fit(spec, expert_demonstrations(system, count=8))
    r = result.robustness
    assert r.set["kind"] == "relative" and r.set["certified_on"] == "an ellipsoid that contains the box"
    assert [c.name for c in r.candidates] == ["learned", "behaviour_cloning", "identified_lqr", "set_robust"]
    assert torch.equal(r.candidate("learned").K, result.K)
    for c in r.candidates:
        assert c.K is not None and 0 <= c.stable_fraction <= 1
        if c.certified:  # the guarantee holds on the draws: no sampled cost above the bound
            assert (
                c.cost_quantiles["max"] is not None and c.cost_quantiles["max"] <= c.certified_worst_case_cost
            )
    assert r.recommended in {c.name for c in r.candidates}


def test_an_ellipsoid_of_the_wrong_shape_is_refused_naming_the_field():
    trajectories = expert_demonstrations(double_integrator(), count=2)
    eye = torch.eye(3).tolist()
    bad = {
        "set": {"kind": "ellipsoid", "A_bar": torch.eye(2).tolist(), "B_bar": [[0.0], [1.0]], "D": eye[:2]}
    }
    with pytest.raises(SpecError, match="robustness.set.D"):
        fit(FitSpec(layer="dare", iterations=1, robustness=bad), trajectories)


def test_a_fit_that_diverges_at_the_default_rate_backs_off_and_recovers():
    """Weights a thousand times apart (an expert's true Q and R, known): the first steps from the
    good start throw the loss up by orders of magnitude; the fit backs off and ends with the
    expert's gain."""
    system = dc_motor()
    Q, R = torch.diag(torch.tensor([100.0, 1.0, 1.0], dtype=F64)), 0.01 * torch.eye(1, dtype=F64)
    K_expert = dare_lqr(system.A, system.B, Q, R).K
    known = {"Q": Q.tolist(), "R": R.tolist()}
    result = fit(FitSpec(layer="dare", known=known, iterations=60), expert_demonstrations(system, K=K_expert))
    assert result.backoffs and "diverged" in {w.code for w in result.warnings}
    assert [b.lr for b in result.backoffs] == [0.01 / 2 ** (i + 1) for i in range(len(result.backoffs))]
    assert float(stationary_cost(system.A, system.B, result.K, Q, R)) <= 1.02 * float(
        stationary_cost(system.A, system.B, K_expert, Q, R)
    )


def test_a_delay_the_training_data_cannot_pair_is_refused_naming_the_field():
    short = expert_demonstrations(double_integrator(), count=1, horizon=3)
    with pytest.raises(ShapeError, match="action_delay"):
        fit(FitSpec(layer="dare", iterations=1, action_delay=3), short)
    fine = fit(FitSpec(layer="dare", iterations=1, action_delay=2), short)  # one pair per trajectory
    assert fine.data_checks.applied_delay == 2


def test_thin_data_no_robust_design_can_use_fail_saying_why_and_what_to_do():
    """4 demonstrations of a cart-pole that place the model so badly that the cloned gain is
    unstable with it: no part of the confidence set has a robust gain."""
    trajectories = expert_demonstrations(cart_pole(), count=4, horizon=30, seed=13)
    with pytest.raises(FitError, match="behaviour-cloned gain gives an unstable closed loop.*layer dare"):
        fit(FitSpec(layer="robust"), trajectories)


def test_the_robust_bound_reported_is_the_layers_at_the_best_iterate_not_a_cold_solve():
    """2 demonstrations of a cart-pole, the weights learned: at the best iterate the warm-started
    layer solves, a cold solve (Newton, then the SDP) fails numerically."""
    trajectories = expert_demonstrations(cart_pole(), count=2, horizon=30, seed=14)
    result = fit(FitSpec(layer="robust", learn=["Q", "R"]), trajectories)
    assert result.worst_case_cost is not None and math.isfinite(result.worst_case_cost)


def test_a_robust_fit_with_an_experts_ill_scaled_weights_known_ends_at_the_experts_gain():
    """Q and R six decades apart: Newton's last step at a certified warm start used to leave the
    optimum, and the SDP then called the same problem infeasible, failing the fit."""
    system = dc_motor()
    Q, R = torch.diag(torch.tensor([1e3, 1.0, 1e-2], dtype=F64)), torch.tensor([[1e-3]], dtype=F64)
    K_expert = dare_lqr(system.A, system.B, Q, R).K
    trajectories = expert_demonstrations(system, count=16, horizon=60, seed=5, K=K_expert)
    # The failure came at iteration 61 of 200.
    spec = FitSpec(layer="robust", known={"Q": Q.tolist(), "R": R.tolist()}, iterations=70)
    result = fit(spec, trajectories)
    cost = float(stationary_cost(system.A, system.B, result.K, Q, R, 1.0))
    assert cost <= 1.01 * float(stationary_cost(system.A, system.B, K_expert, Q, R, 1.0))
