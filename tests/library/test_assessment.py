"""Evaluation: stability, stationary cost, sampling from the set, rollouts."""

import numpy as np
import pytest
import scipy.linalg
import torch

from robustlqr import assessment
from robustlqr.errors import ShapeError
from robustlqr.experiments.problems import stable_system
from robustlqr.layers import dare_lqr
from tests.systems import F64, eye, random_system, spd


def test_stationary_cost_matches_scipy_lyapunov():
    A, B = random_system(4, 2, seed=1)
    Q, R = spd(4, 2), spd(2, 3)
    K = dare_lqr(A, B, Q, R).K
    F = (A + B @ K).numpy()
    W = scipy.linalg.solve_discrete_lyapunov(F, 0.09 * np.eye(4))
    expected = np.trace((Q.numpy() + K.numpy().T @ R.numpy() @ K.numpy()) @ W)
    assert float(assessment.stationary_cost(A, B, K, Q, R, 0.3)) == pytest.approx(expected, rel=1e-10)


def test_stationary_cost_of_the_lqr_gain_is_its_own_cost():
    A, B = random_system(3, 3, seed=2, batch=(6,))
    solution = dare_lqr(A, B, eye(3), eye(3), 0.5)
    assert torch.allclose(
        assessment.stationary_cost(A, B, solution.K, eye(3), eye(3), 0.5), solution.cost, rtol=1e-9
    )


def test_unstable_closed_loops_cost_infinity_and_report_their_radius():
    A = torch.stack([0.5 * eye(2), 1.2 * eye(2)])
    B = torch.zeros(2, 2, 1, dtype=F64)
    K = torch.zeros(1, 2, dtype=F64)
    cost = assessment.stationary_cost(A, B, K, eye(2), eye(1))
    assert float(cost[0]) == pytest.approx(2 / 0.75)
    assert cost[1] == float("inf")
    assert torch.allclose(assessment.spectral_radius(A, B, K), torch.tensor([0.5, 1.2], dtype=F64))


@pytest.mark.parametrize("boundary", [False, True])
def test_sampled_models_lie_in_the_set(boundary, generator):
    A_bar, B_bar = stable_system(3, 2, seed=3)
    D = spd(5, 4, 10.0, 40.0)
    A, B = assessment.sample_models(A_bar, B_bar, D, 400, boundary=boundary, generator=generator)
    delta = torch.cat([A - A_bar, B - B_bar], dim=-1).mT
    largest = torch.linalg.eigvalsh(delta.mT @ D @ delta)[:, -1]
    assert float(largest.max()) <= 1 + 1e-10
    if boundary:
        assert torch.allclose(largest, torch.ones(400, dtype=F64))
    else:
        assert float(largest.min()) < 0.9


def test_rollout_costs_approach_the_stationary_cost(generator):
    A, B = stable_system(2, 1, seed=5)
    K = dare_lqr(A, B, eye(2), eye(1)).K
    x0 = torch.zeros(2000, 2, dtype=F64)
    rollout = assessment.rollout(A, B, K, eye(2), eye(1), x0, horizon=200, sigma=0.5, generator=generator)
    assert rollout.states.shape == (2000, 201, 2) and rollout.costs.shape == (2000, 200)
    late_average = float(rollout.costs[:, 100:].mean())
    assert late_average == pytest.approx(
        float(assessment.stationary_cost(A, B, K, eye(2), eye(1), 0.5)), rel=0.03
    )


def test_noise_free_rollout_follows_the_closed_loop():
    A, B = stable_system(3, 2, seed=6)
    K = dare_lqr(A, B, eye(3), eye(2)).K
    x0 = torch.ones(3, dtype=F64)
    rollout = assessment.rollout(A, B, K, eye(3), eye(2), x0, horizon=4)
    expected = torch.linalg.matrix_power(A + B @ K, 4) @ x0
    assert torch.allclose(rollout.states[-1], expected)
    assert torch.allclose(rollout.actions[0], K @ x0)
    assert float(rollout.costs[0]) == pytest.approx(float(x0 @ x0 + (K @ x0) @ (K @ x0)))


def test_gains_rolled_out_on_given_noise_each_see_the_same_draws():
    A, B = stable_system(3, 2, seed=8)
    gains = torch.stack([dare_lqr(A, B, eye(3), r * eye(2)).K for r in (0.5, 1.0, 4.0)])
    x0 = torch.randn(5, 3, dtype=F64, generator=torch.Generator().manual_seed(1))
    noise = torch.randn(7, 5, 3, dtype=F64, generator=torch.Generator().manual_seed(2))
    together = assessment.rollout(A, B, gains[:, None], eye(3), eye(2), x0, 7, 0.3, noise=noise)
    assert together.costs.shape == (3, 5, 7)
    for i, K in enumerate(gains):
        alone = assessment.rollout(A, B, K, eye(3), eye(2), x0, 7, 0.3, noise=noise)
        assert torch.allclose(together.states[i], alone.states, rtol=1e-13, atol=1e-13)
    x1 = (A + B @ gains[0]) @ x0[0] + 0.3 * noise[0, 0]
    assert torch.allclose(together.states[0, 0, 1], x1)
    with pytest.raises(ShapeError, match="noise"):
        assessment.rollout(A, B, gains[0], eye(3), eye(2), x0, 6, 0.3, noise=noise)


def test_worst_case_bound_is_infinite_when_no_certificate_exists():
    A_bar, B_bar = stable_system(2, 1, seed=7)
    K = torch.zeros(1, 2, dtype=F64)
    assert float(assessment.worst_case_bound(A_bar, B_bar, K, eye(2), eye(1), 0.05 * eye(3), 0.1)) == float(
        "inf"
    )


@pytest.mark.parametrize("seed", range(4))
def test_the_certificates_own_check_of_a_solution_is_cvxpys(seed):
    """The equality form's violation computed from the solution's values is the one cvxpy's
    evaluation of the constraints gives: at the solver's answer, and at a point off it."""
    n, m = 3, 2
    A_bar, B_bar = stable_system(n, m, seed=seed)
    D = 40.0 * spd(n + m, seed=seed)
    K = dare_lqr(A_bar, B_bar, eye(n), eye(m)).K
    mu = torch.cat([A_bar, B_bar], -1)
    inputs = assessment.robust_program_inputs(mu, D, eye(n), eye(m))
    data = dict(zip(assessment.ROBUST_PARAMETERS, inputs, strict=True))
    problem = assessment._certificate_problem(n, m)
    value = assessment._solve_certificate(
        problem, {k: v.numpy() for k, v in data.items()} | {"K": K.numpy()}, assessment._relative_violation
    )
    assert isinstance(value, float) and np.isfinite(value)
    ours, theirs = assessment._equality_form_violation(problem), assessment._relative_violation(problem)
    assert ours == pytest.approx(theirs, rel=1e-9, abs=1e-15)
    Xi, lam = problem.variables()
    Xi.value = Xi.value + 1e-3 * np.eye(n + m)  # off the equalities and the LMI's edge
    lam.value = 0.5 * lam.value
    ours, theirs = assessment._equality_form_violation(problem), assessment._relative_violation(problem)
    assert theirs > 1e-6 and ours == pytest.approx(theirs, rel=1e-9)
