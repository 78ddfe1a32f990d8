"""Implicit differentiation of matrix fixed points X* = T(X*, theta).

Both exact solvers in this library compute such a fixed point: the discrete Lyapunov (Stein)
equation X = F X F^T + C and the discrete algebraic Riccati equation P = Ric(P; A, B, Q, R).
In both, the derivative of T with respect to X at the solution is a congruence,

    dT/dX [dX] = M^T dX M,        M stable (spectral radius < 1),

with M = F^T for Stein and M = A + B K (the optimal closed loop) for Riccati. So the
implicit function theorem gives the vector-Jacobian product in one generic form: for an
incoming gradient Xbar, solve the adjoint Stein equation S = M S M^T + Xbar and pull S back
through T's dependence on theta with ordinary autograd. The solver itself is never unrolled.
"""

from collections.abc import Callable
from typing import Any, cast

import torch

from robustlqr.errors import UnstableClosedLoopError

MAX_DOUBLING_STEPS = 64
DOUBLING_CONVERGED = 1e-8


def stein_doubling(F: torch.Tensor, C: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Solve X = F X F^T + C by doubling, X = sum_k F^k C F^kT, summed 2^j terms at a time.

    Returns X and a boolean mask over the batch, True where the series converged (which it
    does iff the spectral radius of F is below one). The next increment is bounded by
    |F^(2^j)|^2 |X|, so the sum stops once every |F^(2^j)| <= DOUBLING_CONVERGED.
    No autograd: see `stein`.
    """
    X, F_power = C.clone(), F.clone()
    for _ in range(MAX_DOUBLING_STEPS):
        # Stops on NaN too (the comparison is False); the mask below then reports it.
        if not bool(F_power.abs().max() > DOUBLING_CONVERGED):
            break
        X = X + F_power @ X @ F_power.mT
        F_power = F_power @ F_power
    converged = (F_power.abs().amax(dim=(-2, -1)) <= DOUBLING_CONVERGED) & torch.isfinite(X).all(dim=-1).all(
        dim=-1
    )
    return X, converged


class _FixedPoint(torch.autograd.Function):
    """X* with X* = T(X*, *theta), differentiated implicitly (see the module docstring)."""

    @staticmethod
    def forward(
        ctx: Any,
        solve: Callable[..., torch.Tensor],
        fixed_point_map: Callable[..., torch.Tensor],
        contraction: Callable[..., torch.Tensor],
        *theta: torch.Tensor,
    ) -> torch.Tensor:
        X = solve(*theta)
        ctx.fixed_point_map, ctx.contraction = fixed_point_map, contraction
        ctx.save_for_backward(X, *theta)
        return X

    @staticmethod
    def backward(ctx: Any, X_bar: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        if torch.is_grad_enabled():  # create_graph=True: a second derivative is being built
            raise NotImplementedError("implicit fixed points give first derivatives only")
        X, *theta = ctx.saved_tensors
        M = ctx.contraction(X, *theta)
        S, converged = stein_doubling(M, X_bar)
        if not bool(converged.all()):
            raise UnstableClosedLoopError(
                "adjoint Stein equation diverged: the fixed point's linearisation is not stable"
            )
        with torch.enable_grad():
            theta = [t.detach().requires_grad_(t.requires_grad) for t in theta]
            T = ctx.fixed_point_map(X.detach(), *theta)
            wanted = [t for t in theta if t.requires_grad]
            grads = iter(torch.autograd.grad(T, wanted, S, allow_unused=True)) if wanted else iter(())
        theta_bar = [next(grads) if t.requires_grad else None for t in theta]
        return (None, None, None, *theta_bar)


def fixed_point(
    solve: Callable[..., torch.Tensor],
    fixed_point_map: Callable[..., torch.Tensor],
    contraction: Callable[..., torch.Tensor],
    *theta: torch.Tensor,
) -> torch.Tensor:
    """X = solve(*theta), differentiable in theta, where the solution satisfies

        fixed_point_map(X, *theta) == X,
        d fixed_point_map / dX [dX] == M^T dX M  with  M = contraction(X, *theta).

    `solve` runs without autograd; gradients come from `fixed_point_map` alone. First
    derivatives only: asking for a second derivative through the fixed point raises.
    """
    return cast(torch.Tensor, _FixedPoint.apply(solve, fixed_point_map, contraction, *theta))  # type: ignore[no-untyped-call]


def _stein_map(X: torch.Tensor, F: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
    return F @ X @ F.mT + C


def _solve_stein(F: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
    X, converged = stein_doubling(F, C)
    if not bool(converged.all()):
        raise UnstableClosedLoopError("the Stein equation X = F X F^T + C needs F stable")
    return X


def stein(F: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
    """The solution of X = F X F^T + C (F stable), differentiable in F and C."""
    return fixed_point(_solve_stein, _stein_map, lambda X, F, C: F.mT, F, C)
