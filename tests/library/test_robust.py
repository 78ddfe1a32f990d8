"""The corrected LMI-Robust-LQR layer: limits, monotonicity, and that its bound is a bound."""

import cvxpy as cp
import numpy as np
import pytest
import torch

from robustlqr.assessment import (
    _certificate_problem,
    _equality_form_violation,
    _solve_certificate,
    sampled_worst_case,
    stationary_cost,
    worst_case_bound,
)
from robustlqr.errors import InfeasibleError
from robustlqr.experiments.problems import stable_system
from robustlqr.imitation import synthetic_expert
from robustlqr.layers import dare_lqr, robust_lqr
from robustlqr.programs import ROBUST_PARAMETERS, robust_program_inputs
from tests.systems import F64, eye

SIGMA = 0.1


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_tiny_sets_recover_nominal_lqr_at_rate_d_to_the_minus_half(seed):
    """D = d I: the set's radius is d^-1/2, and the bound's excess over the nominal cost is first
    order in it. At d = 1e6 the excess is 0.05 % to 0.26 % on these systems (the notes measured
    0.16 %), at d = 1e8 ten times less: the layer converges to nominal LQR at the exact rate."""
    A, B = stable_system(3, 3, seed=seed)
    nominal = dare_lqr(A, B, eye(3), eye(3), SIGMA)
    d = torch.tensor([1e6, 1e8], dtype=F64)
    robust = robust_lqr(A, B, eye(3), eye(3), d[:, None, None] * eye(6), SIGMA)
    excess = robust.cost / nominal.cost - 1
    assert 0 < float(excess[0]) <= 3e-3
    assert 0 < float(excess[1]) <= 3e-4
    assert float(excess[1] / excess[0]) == pytest.approx(0.1, rel=0.05)
    K_distance = (robust.K - nominal.K).norm(dim=(-2, -1)) / nominal.K.norm()
    assert float(K_distance[0]) <= 3e-3 and float(K_distance[1]) <= 3e-4


def test_bound_does_not_increase_as_the_set_shrinks():
    A, B = stable_system(3, 3, seed=2)
    d = torch.tensor([30.0, 100.0, 300.0, 1e3, 1e4, 1e5, 1e6], dtype=F64)
    costs = robust_lqr(A, B, eye(3), eye(3), d[:, None, None] * eye(6), SIGMA).cost
    assert bool((costs[1:] <= costs[:-1] * (1 + 1e-9)).all()), costs
    assert float(costs[0]) > 1.05 * float(costs[-1])


@pytest.mark.parametrize("n,m,seed", [(3, 3, 3), (2, 1, 4)])
def test_bound_holds_on_models_sampled_from_the_set(n, m, seed, generator):
    A, B = stable_system(n, m, seed=seed)
    D = torch.diag(torch.linspace(15.0, 40.0, n + m, dtype=F64))
    robust = robust_lqr(A, B, eye(n), eye(m), D, SIGMA)
    worst = sampled_worst_case(A, B, robust.K, eye(n), eye(m), D, SIGMA, count=600, generator=generator)
    radius = torch.linalg.eigvals(worst.A + worst.B @ robust.K).abs().amax(-1)
    assert bool((radius < 1).all())
    assert bool(torch.isfinite(worst.costs).all())
    assert float(worst.worst) <= float(robust.cost)
    # the nominal LQR gain is cheaper on the nominal model, and certified worse over the set
    nominal = dare_lqr(A, B, eye(n), eye(m), SIGMA)
    assert float(stationary_cost(A, B, robust.K, eye(n), eye(m), SIGMA)) >= float(nominal.cost)
    assert float(worst_case_bound(A, B, nominal.K, eye(n), eye(m), D, SIGMA)) >= float(robust.cost)


def test_certificate_of_the_robust_gain_equals_the_layers_bound():
    A, B = stable_system(3, 3, seed=5)
    D = torch.diag(torch.linspace(20.0, 50.0, 6, dtype=F64))
    robust = robust_lqr(A, B, eye(3), eye(3), D, SIGMA)
    certified = worst_case_bound(A, B, robust.K, eye(3), eye(3), D, SIGMA)
    assert float(certified) == pytest.approx(float(robust.cost), rel=1e-6)
    lqr_gain = dare_lqr(A, B, eye(3), eye(3)).K
    assert float(worst_case_bound(A, B, lqr_gain, eye(3), eye(3), D, SIGMA)) >= float(robust.cost)


def test_too_large_a_set_is_infeasible():
    A, B = stable_system(2, 1, seed=6)
    with pytest.raises(InfeasibleError):
        robust_lqr(A, B, eye(2), eye(1), 0.05 * eye(3), SIGMA)


def printed_robust_sdp(A, B, Q, R, D, sigma):
    """The paper's final SDP exactly as printed (eq:sdp), without the - lambda I term."""
    n, m = B.shape
    mu = np.hstack([A, B])
    Xi = cp.Variable((n + m, n + m), PSD=True)
    lam = cp.Variable(nonneg=True)
    W = Xi[:n, :n]
    M = cp.bmat(
        [
            [np.eye(n), sigma * np.eye(n), np.zeros((n, n + m))],
            [sigma * np.eye(n), W - mu @ Xi @ mu.T, mu @ Xi],
            [np.zeros((n + m, n)), Xi @ mu.T, lam * D - Xi],
        ]
    )
    problem = cp.Problem(cp.Minimize(cp.trace(Q @ W) + cp.trace(R @ Xi[n:, n:])), [(M + M.T) / 2 >> 0])
    problem.solve(solver=cp.CLARABEL)
    Xi = Xi.value
    return problem.value, np.linalg.solve(Xi[:n, :n], Xi[:n, n:]).T


def test_the_papers_printed_sdp_is_no_bound(generator):
    """Erratum: without - lambda I the program is nominal LQR, and its 'bound' is exceeded by
    models in the set; the corrected layer's bound holds on the same models."""
    A, B = stable_system(2, 1, seed=7)
    D, sigma = 2000.0 * eye(3), 0.5
    printed_cost, printed_K = printed_robust_sdp(
        A.numpy(), B.numpy(), eye(2).numpy(), eye(1).numpy(), D.numpy(), sigma
    )
    nominal = dare_lqr(A, B, eye(2), eye(1), sigma)
    assert printed_cost == pytest.approx(float(nominal.cost), rel=1e-4)
    printed_K = torch.as_tensor(printed_K)
    printed = sampled_worst_case(A, B, printed_K, eye(2), eye(1), D, sigma, count=600, generator=generator)
    assert float(printed.worst) > printed_cost
    robust = robust_lqr(A, B, eye(2), eye(1), D, sigma)
    corrected = sampled_worst_case(A, B, robust.K, eye(2), eye(1), D, sigma, count=600, generator=generator)
    assert float(corrected.worst) <= float(robust.cost)


@pytest.mark.parametrize(("n", "m"), [(10, 5), (20, 10)])
def test_certificate_of_the_robust_gain_where_its_equality_form_has_no_interior(n, m):
    """Experts of these sizes: Clarabel fails on the certificate's equality form (Xi = L W L^T
    has rank n of n + m), and the lifted form gives the layer's own bound."""
    system = synthetic_expert(n, m, seed=1, D_range=(20.0, 40.0))
    A, B, D = system.A_bar, system.B_bar, system.D
    robust = robust_lqr(A, B, eye(n), eye(m), D, SIGMA)
    inputs = robust_program_inputs(torch.cat([A, B], dim=-1), D, eye(n), eye(m))
    values = {name: v.numpy() for name, v in zip(ROBUST_PARAMETERS, inputs, strict=True)}
    problem = _certificate_problem(n, m)
    fast = _solve_certificate(problem, values | {"K": robust.K.numpy()}, _equality_form_violation)
    assert isinstance(fast, str)  # the failure the lifted form exists for; if Clarabel mends it, drop this
    certified = worst_case_bound(A, B, robust.K, eye(n), eye(m), D, SIGMA)
    assert float(certified) == pytest.approx(float(robust.cost), rel=1e-5)
