"""Implicit differentiation of solutions defined by an optimality condition F(x, *theta) = 0.

A solver and its optimality condition are kept apart (as in jaxopt's implicit_diff): the solver
runs without autograd and is never unrolled; the gradient comes from F alone, by the implicit
function theorem. Where F(x*, theta) = 0 and dF/dx is invertible at x*,

    dx*/dtheta = -(dF/dx)^-1 dF/dtheta,   so   theta_bar = (dF/dtheta)^T u,  (dF/dx)^T u = -x_bar:

one adjoint linear solve, then one vector-Jacobian product of F in theta (`root_vjp`). How the
adjoint system is solved is the caller's, so each layer keeps its structure:

- the robust layer (`layers.robust`) solves it with the LU factors of dF/dz that its forward
  Newton pass formed (`lu_adjoint`);
- the matrix fixed points X* = T(X*, theta) of `stein` and of the DARE (`layers.dare`), whose
  optimality condition is F(X) = T(X) - X (`fixed_point`), have dT/dX [dX] = M^T dX M with M
  stable (the transposed Stein matrix; the DARE's optimal closed loop A + B K), so their
  adjoint system is one Stein equation S = M S M^T + X_bar, solved by doubling.
"""

import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import torch

from robustlqr.errors import UnstableClosedLoopError

MAX_DOUBLING_STEPS = 64
DOUBLING_CONVERGED = 1e-8

AdjointSolver = Callable[[torch.Tensor], torch.Tensor]
"""v -> u with (dF/dx)^T u = v at the solution."""


def root_vjp(
    optimality: Callable[..., torch.Tensor],
    solution: torch.Tensor,
    theta: Sequence[torch.Tensor],
    cotangent: torch.Tensor,
    solve_adjoint: AdjointSolver,
    wanted: Sequence[bool] | None = None,
) -> list[torch.Tensor | None]:
    """The gradients of theta for the cotangent x_bar of the solution x*(theta) of
    F(x, *theta) = 0, F = optimality, by the implicit function theorem (module docstring).

    Invariant: `solution` is a root, F(solution, *theta) == 0, and dF/dx is invertible there;
    `solve_adjoint(v)` returns u with (dF/dx)^T u = v at that root. Then the result is
    (dF/dtheta)^T u for u = solve_adjoint(-cotangent). theta[i]'s gradient is None where
    `wanted[i]` is False (default: all wanted) or F does not depend on it. For backward passes:
    the result is not itself differentiable (first derivatives only).
    """
    wanted = [True] * len(theta) if wanted is None else list(wanted)
    u = solve_adjoint(-cotangent)
    with torch.enable_grad():
        leaves = [t.detach().requires_grad_(w) for t, w in zip(theta, wanted, strict=True)]
        F = optimality(solution.detach(), *leaves)
        needed = [t for t in leaves if t.requires_grad]
        grads = iter(torch.autograd.grad(F, needed, u, allow_unused=True)) if needed else iter(())
    return [next(grads) if w else None for w in wanted]


def lu_adjoint(lu: torch.Tensor, pivots: torch.Tensor) -> AdjointSolver:
    """`solve_adjoint` from LU factors (torch.linalg.lu_factor's) of a batch of Jacobians dF/dx
    (B, N, N), for vectors v (B, N)."""
    return lambda v: torch.linalg.lu_solve(lu, pivots, v[..., None], adjoint=True)[..., 0]


def stein_doubling(F: torch.Tensor, C: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Solve X = F X F^T + C by doubling, X = sum_k F^k C F^kT, summed 2^j terms at a time.

    Returns X and a boolean mask over the batch, True where the series converged (which it
    does iff the spectral radius of F is below one). The next increment is bounded by
    |F^(2^j)|^2 |X|, so an element's sum stops once its |F^(2^j)| <= DOUBLING_CONVERGED: each
    element of a batch takes the steps it would take alone. No autograd: see `stein`.
    """
    X, F_power = C.clone(), F.clone()
    for _ in range(MAX_DOUBLING_STEPS):
        # An element whose power overflowed diverges: it stops too (NaN compares False), and the
        # mask below reports it.
        largest = F_power.abs().amax(dim=(-2, -1))
        going = (largest > DOUBLING_CONVERGED) & (largest < math.inf)
        if not bool(going.any()):
            break
        step = going[..., None, None]
        X = torch.where(step, X + F_power @ X @ F_power.mT, X)
        F_power = torch.where(step, F_power @ F_power, F_power)
    converged = (F_power.abs().amax(dim=(-2, -1)) <= DOUBLING_CONVERGED) & torch.isfinite(X).all(dim=-1).all(
        dim=-1
    )
    return X, converged


class _Root(torch.autograd.Function):
    """x* = solve(*theta), differentiated by `root_vjp` (see `implicit_root`)."""

    @staticmethod
    def forward(
        ctx: Any,
        solve: Callable[..., torch.Tensor],
        optimality: Callable[..., torch.Tensor],
        adjoint: Callable[..., AdjointSolver],
        *theta: torch.Tensor,
    ) -> torch.Tensor:
        x = solve(*theta)
        ctx.optimality, ctx.adjoint = optimality, adjoint
        ctx.save_for_backward(x, *theta)
        return x

    @staticmethod
    def backward(ctx: Any, x_bar: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        if torch.is_grad_enabled():  # create_graph=True: a second derivative is being built
            raise NotImplementedError("implicit fixed points give first derivatives only")
        x, *theta = ctx.saved_tensors
        solve_adjoint = ctx.adjoint(x, *theta)
        theta_bar = root_vjp(ctx.optimality, x, theta, x_bar, solve_adjoint, ctx.needs_input_grad[3:])
        return (None, None, None, *theta_bar)


def implicit_root(
    solve: Callable[..., torch.Tensor],
    optimality: Callable[..., torch.Tensor],
    adjoint: Callable[..., AdjointSolver],
    *theta: torch.Tensor,
) -> torch.Tensor:
    """x = solve(*theta), differentiable in theta, where the solution satisfies

        optimality(x, *theta) == 0,  and  adjoint(x, *theta) solves (d optimality / dx)^T u = v.

    `solve` runs without autograd; gradients come from `optimality` alone (`root_vjp`). First
    derivatives only: asking for a second derivative through the solution raises.
    """
    return cast(torch.Tensor, _Root.apply(solve, optimality, adjoint, *theta))  # type: ignore[no-untyped-call]


def fixed_point(
    solve: Callable[..., torch.Tensor],
    fixed_point_map: Callable[..., torch.Tensor],
    contraction: Callable[..., torch.Tensor],
    *theta: torch.Tensor,
) -> torch.Tensor:
    """X = solve(*theta), differentiable in theta, where the solution satisfies

        fixed_point_map(X, *theta) == X,
        d fixed_point_map / dX [dX] == M^T dX M  with  M = contraction(X, *theta) stable.

    The root of F(X) = fixed_point_map(X) - X, whose adjoint system (dF/dX)^T U = M U M^T - U = v
    is the Stein equation U = M U M^T - v (`implicit_root`).
    """

    def optimality(X: torch.Tensor, *theta: torch.Tensor) -> torch.Tensor:
        return fixed_point_map(X, *theta) - X

    def adjoint(X: torch.Tensor, *theta: torch.Tensor) -> AdjointSolver:
        return _stein_adjoint(contraction(X, *theta))

    return implicit_root(solve, optimality, adjoint, *theta)


def _stein_adjoint(M: torch.Tensor) -> AdjointSolver:
    def solve_adjoint(v: torch.Tensor) -> torch.Tensor:
        U, converged = stein_doubling(M, -v)
        if not bool(converged.all()):
            raise UnstableClosedLoopError(
                "adjoint Stein equation diverged: the fixed point's linearisation is not stable"
            )
        return U

    return solve_adjoint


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
