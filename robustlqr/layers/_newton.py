"""Batched damped Newton for square systems F(z, *theta) = 0, one small system per batch element.

The Jacobian is the caller's (exact). Each iteration factors J (LU) and takes the Newton step,
shortened by backtracking until the new point is admissible (a caller's predicate, e.g. a matrix
that must stay positive definite) and lowers |F|^2 by a sufficient amount below the largest of
its last MERIT_MEMORY values (a non-monotone rule: measured, it took 11 iterations where the
monotone rule took 19 on a problem with n = 20, m = 10, and certified as many problems).
Elements leave the iteration as soon as they converge or fail, so a batch with a few hard
elements costs the work of those few.

Convergence: once |F|_inf <= tolerance x (1 + |z|_inf) the full step is taken and the element is
done; the factorisation of that last Jacobian (at a point within one quadratically small step of
the returned z) is kept, for the implicit-function backward pass (`NewtonResult.lu`).
"""

from collections.abc import Callable
from dataclasses import dataclass

import torch

SUFFICIENT_DECREASE = 1e-4
MAX_STEP_HALVINGS = 10
MERIT_MEMORY = 5


@dataclass
class NewtonResult:
    """Per element: the last iterate z (B, N); converged; stopped_at_boundary (the caller's
    boundary test said to stop); iterations; and LU factors (lu, pivots) of the Jacobian at the
    last iterate that had one (invalid, all zero, where `factored` is False)."""

    z: torch.Tensor
    converged: torch.Tensor
    stopped_at_boundary: torch.Tensor
    iterations: torch.Tensor
    lu: torch.Tensor
    pivots: torch.Tensor
    factored: torch.Tensor


def _merit(F: torch.Tensor) -> torch.Tensor:
    return (F * F).sum(-1)


def _newton_step(lu, pivots, ok, J, F) -> torch.Tensor:
    """-J^-1 F; by the pseudo-inverse where J is singular (`ok` False)."""
    step = -torch.linalg.lu_solve(lu, pivots, F[..., None])[..., 0]
    if not bool(ok.all()):
        singular = ~ok
        step[singular] = -(torch.linalg.pinv(J[singular]) @ F[singular][..., None])[..., 0]
    return step


def _line_search(fun, admissible, z, step, reference, theta, searching):
    """Per element, the largest fraction 2^-j (j < MAX_STEP_HALVINGS) of the step to an
    admissible point with sufficient decrease of |F|^2; (fraction, found, full step inadmissible).
    The full step is tried first (near the solution it is always taken); the other fractions,
    where it fails, all in one batched evaluation."""
    count = len(z)
    found = torch.zeros(count, dtype=torch.bool, device=z.device)
    best = torch.zeros(count, dtype=z.dtype, device=z.device)
    full_step_cut = torch.zeros_like(found)
    merit = reference
    for fractions in (
        torch.ones(1, dtype=z.dtype, device=z.device),
        0.5 ** torch.arange(1, MAX_STEP_HALVINGS, dtype=z.dtype, device=z.device),
    ):
        elements = torch.nonzero(searching & ~found)[:, 0]
        if len(elements) == 0:
            break
        trials = z[elements][None] + fractions[:, None, None] * step[elements][None]  # (J, S, N)
        flat = trials.reshape(-1, z.shape[-1])
        th = tuple(
            t[elements].expand(len(fractions), *t[elements].shape).reshape(-1, *t.shape[1:]) for t in theta
        )
        inside = admissible(flat, *th)
        ok = torch.zeros_like(inside)
        if bool(inside.any()):
            target = ((1 - 2 * SUFFICIENT_DECREASE * fractions[:, None]) * merit[elements][None]).reshape(-1)
            ok[inside] = _merit(fun(flat[inside], *(t[inside] for t in th))) <= target[inside]
        ok = ok.reshape(len(fractions), len(elements))
        if len(fractions) == 1:
            full_step_cut[elements] = ~inside
        first = torch.argmax(ok.to(torch.int8), dim=0)  # the largest acceptable fraction
        any_ok = ok.any(dim=0)
        found[elements] = any_ok
        best[elements] = torch.where(any_ok, fractions[first], 0.0)
    return best, found, full_step_cut


def solve(
    fun: Callable,
    residual_and_jacobian: Callable,
    z0: torch.Tensor,
    theta: tuple[torch.Tensor, ...],
    admissible: Callable[..., torch.Tensor],
    *,
    tolerance: float,
    max_iterations: int,
    stop_at_boundary: Callable[..., torch.Tensor] | None = None,
) -> NewtonResult:
    """Damped Newton from z0 on fun(z, *theta) = 0, batched over the first dimension;
    residual_and_jacobian(z, *theta) -> (F, dF/dz).

    admissible(z, *theta) -> (B,) bool: the region the iterates must stay in (z0 must be in it).
    stop_at_boundary(z, *theta) -> (B,) bool, optional: asked after two iterations in a row whose
    full step left the admissible region; where True, the element stops there (for a caller that
    continues on another system).
    """
    batch, size = z0.shape
    z = z0.clone()
    lu = torch.zeros(batch, size, size, dtype=z.dtype, device=z.device)
    pivots = torch.zeros(batch, size, dtype=torch.int32, device=z.device)
    factored = torch.zeros(batch, dtype=torch.bool, device=z.device)
    converged = torch.zeros_like(factored)
    at_boundary = torch.zeros_like(factored)
    iterations = torch.zeros(batch, dtype=torch.int64, device=z.device)
    cut_streak = torch.zeros(batch, dtype=torch.int64, device=z.device)
    history = torch.zeros(batch, MERIT_MEMORY, dtype=z.dtype, device=z.device)
    active = torch.arange(batch, device=z.device)
    for _ in range(max_iterations):
        if active.numel() == 0:
            break
        th = tuple(t[active] for t in theta)
        za = z[active]
        F, J = residual_and_jacobian(za, *th)
        lu_a, piv_a, info = torch.linalg.lu_factor_ex(J)
        ok = info == 0
        lu[active], pivots[active], factored[active] = lu_a, piv_a, ok
        iterations[active] += 1
        step = _newton_step(lu_a, piv_a, ok, J, F)
        done = F.abs().amax(-1) <= tolerance * (1 + za.abs().amax(-1))
        # Converged elements take the full step; the others search along it, all trial
        # fractions 1, 1/2, ..., 2^-(MAX_STEP_HALVINGS - 1) in one batched evaluation.
        history[active] = torch.cat([history[active][:, 1:], _merit(F)[:, None]], dim=1)
        reference = history[active].amax(dim=1)
        fraction, accepted, full_step_cut = _line_search(
            fun, admissible, za, step, reference, th, searching=~done
        )
        accepted |= done
        fraction = torch.where(done, 1.0, fraction)
        z[active] = torch.where(accepted[:, None], za + fraction[:, None] * step, za)
        converged[active] = done
        cut_streak[active] = torch.where(full_step_cut & ~done, cut_streak[active] + 1, 0)
        leaving = done | ~accepted
        if stop_at_boundary is not None:
            streak = (cut_streak[active] >= 2) & ~leaving
            if bool(streak.any()):
                boundary = torch.zeros_like(streak)
                boundary[streak] = stop_at_boundary(z[active][streak], *(t[streak] for t in th))
                at_boundary[active] = boundary
                leaving |= boundary
        active = active[~leaving]
    return NewtonResult(z, converged, at_boundary, iterations, lu, pivots, factored)
