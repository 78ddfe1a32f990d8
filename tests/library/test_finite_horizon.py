"""Finite-horizon LQR against an independent solution of the same quadratic program."""

import numpy as np
import pytest
import torch

from robustlqr.layers import dare_lqr, finite_horizon_lqr
from tests.systems import F64, random_system, spd


def qp_solution(A, B, Q, R, x0, T):
    """Minimise the planned cost over u_0..u_{T-1} directly: states are linear in the actions,
    x = G x0 + H u, so the cost is a least-squares problem."""
    n, m = B.shape
    G = np.vstack([np.linalg.matrix_power(A, t) for t in range(T + 1)])
    H = np.zeros(((T + 1) * n, T * m))
    for t in range(1, T + 1):
        for s in range(t):
            H[t * n : (t + 1) * n, s * m : (s + 1) * m] = np.linalg.matrix_power(A, t - 1 - s) @ B
    Qbar = np.kron(np.eye(T + 1), Q)
    Rbar = np.kron(np.eye(T), R)
    u = np.linalg.solve(H.T @ Qbar @ H + Rbar, -H.T @ Qbar @ G @ x0)
    x = G @ x0 + H @ u
    return x.reshape(T + 1, n), u.reshape(T, m), float(x @ Qbar @ x + u @ Rbar @ u)


@pytest.mark.parametrize("n,m,T", [(2, 1, 5), (3, 3, 10), (4, 2, 7)])
def test_plan_matches_the_quadratic_program(n, m, T):
    A, B = random_system(n, m, seed=n + m + T)
    Q, R = spd(n, 1), spd(m, 2)
    x0 = torch.randn(n, dtype=F64, generator=torch.Generator().manual_seed(3))
    plan = finite_horizon_lqr(A, B, Q, R, x0, T)
    states, actions, cost = qp_solution(A.numpy(), B.numpy(), Q.numpy(), R.numpy(), x0.numpy(), T)
    assert plan.K.shape == (T, m, n) and plan.states.shape == (T + 1, n) and plan.actions.shape == (T, m)
    np.testing.assert_allclose(plan.states.numpy(), states, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(plan.actions.numpy(), actions, rtol=1e-9, atol=1e-10)
    assert float(plan.cost) == pytest.approx(cost, rel=1e-10)


def test_first_gain_tends_to_the_infinite_horizon_gain():
    A, B = random_system(3, 2, seed=4)
    Q, R = spd(3, 1), spd(2, 2)
    plan = finite_horizon_lqr(A, B, Q, R, torch.ones(3, dtype=F64), horizon=300)
    assert float((plan.K[0] - dare_lqr(A, B, Q, R).K).abs().max()) <= 1e-10


def test_batches_of_systems_and_initial_states_broadcast():
    A, B = random_system(3, 2, seed=5, batch=(4,))
    x0 = torch.randn(5, 1, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    plan = finite_horizon_lqr(A, B, spd(3, 1), spd(2, 2), x0, horizon=8)
    assert plan.states.shape == (5, 4, 9, 3) and plan.K.shape == (5, 4, 8, 2, 3)
    single = finite_horizon_lqr(A[2], B[2], spd(3, 1), spd(2, 2), x0[3, 0], horizon=8)
    assert torch.allclose(plan.states[3, 2], single.states)
