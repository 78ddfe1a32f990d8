"""Finite-horizon LQR, the unconstrained case of differentiable MPC (Amos et al. 2018).

    minimise  sum_{t<T} (x_t^T Q x_t + u_t^T R u_t) + x_T^T Q x_T
    s.t.      x_{t+1} = A x_t + B u_t,  x_0 given,

solved exactly by the backward Riccati recursion (time-varying gains u_t = K_t x_t) and a
forward rollout. The recursion is the closed-form solution, not an iteration to convergence,
so autograd through it gives the exact gradient that mpc.pytorch obtains from the KKT system.
"""

from dataclasses import dataclass

import torch

from robustlqr import _checks
from robustlqr._checks import ArrayLike
from robustlqr.errors import InaccurateSolutionError, ShapeError
from robustlqr.layers.dare import lqr_gain


@dataclass(frozen=True)
class FiniteHorizonSolution:
    """K (..., T, m, n) time-varying gains; states (..., T+1, n) the planned x_0..x_T;
    actions (..., T, m) the planned u_0..u_{T-1}; cost (...) the planned cost x_0^T P_0 x_0."""

    K: torch.Tensor
    states: torch.Tensor
    actions: torch.Tensor
    cost: torch.Tensor


def finite_horizon_lqr(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, x0: ArrayLike, horizon: int
) -> FiniteHorizonSolution:
    """Plan `horizon` steps from x0 (..., n); A, B, Q > 0, R > 0 as in `dare_lqr`."""
    A, B, n, m = _checks.system(A, B)
    Q = _checks.positive_definite("Q", Q, n)
    R = _checks.positive_definite("R", R, m)
    x0 = _checks.as_float64("x0", x0)
    if x0.ndim < 1 or x0.shape[-1] != n:
        raise ShapeError(f"x0 must have shape (..., {n}), got {tuple(x0.shape)}", "x0")
    horizon = _checks.positive_int("horizon", horizon)
    batch = _checks.batch_shape(A=(A, 2), B=(B, 2), Q=(Q, 2), R=(R, 2), x0=(x0, 1))
    A, B = A.expand(*batch, n, n), B.expand(*batch, n, m)
    Q, R = Q.expand(*batch, n, n), R.expand(*batch, m, m)

    P, gains = Q, []
    for _ in range(horizon):
        K = lqr_gain(P, A, B, R)
        P = Q + A.mT @ P @ (A + B @ K)  # Ric(P), reusing this step's gain
        P = (P + P.mT) / 2
        gains.append(K)
    gains.reverse()
    if not bool(torch.isfinite(P).all()):
        raise InaccurateSolutionError(
            f"the Riccati recursion overflowed within {horizon} steps: the cost-to-go grows without"
            " bound (is (A, B) stabilisable?)"
        )

    x, states, actions = x0.expand(*batch, n), [x0.expand(*batch, n)], []
    for K in gains:
        u = (K @ x[..., None])[..., 0]
        x = (A @ x[..., None] + B @ u[..., None])[..., 0]
        actions.append(u)
        states.append(x)
    cost = (x0.expand(*batch, n)[..., None, :] @ P @ x0.expand(*batch, n)[..., :, None])[..., 0, 0]
    return FiniteHorizonSolution(
        K=torch.stack(gains, dim=-3),
        states=torch.stack(states, dim=-2),
        actions=torch.stack(actions, dim=-2),
        cost=cost,
    )
