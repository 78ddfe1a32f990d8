"""Batched damped Newton for square systems F(z, *theta) = 0, one small system per batch element,
reusing each factorisation while it keeps contracting (chord steps).

The Jacobian is the caller's (exact). A step solves with the LU factors of the latest Jacobian:
after a fresh factorisation it is Newton's step, shortened by backtracking until the new point
is admissible (the caller's residual says, e.g., whether a matrix stays positive definite) and lowers
|F|^2 by a sufficient amount below the largest of its last MERIT_MEMORY values (a non-monotone
rule: measured, it took 11 iterations where the monotone rule took 19 on a problem with
n = 20, m = 10, and certified as many problems). While full steps cut |F| by at least
CHORD_CONTRACTION, the next step reuses the same factors (a chord step: one residual, no
Jacobian); a chord step that is not admissible, or does not contract enough, asks for a fresh
Jacobian at the point reached. A Jacobian and its factorisation cost several residuals (at
n = 20, m = 10 about 30 ms against 3 ms), so near a solution the chord steps are cheap digits.
Elements leave the iteration as soon as they converge or fail, so a batch with a few hard
elements costs the work of those few.

Convergence: once |F|_inf <= tolerance x (1 + |z|_inf) at a point whose Jacobian was just
formed, the full step is taken and the element is done; the factorisation of that Jacobian (at
a point within one quadratically small step of the returned z) is kept, for the
implicit-function backward pass (`NewtonResult.lu`). A caller with factors from a nearby
problem (a warm start) may pass them: the first steps are then chord steps with them.
"""

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import torch

SUFFICIENT_DECREASE = 1e-4
MAX_STEP_HALVINGS = 10
MERIT_MEMORY = 5
CHORD_CONTRACTION = 0.1
"""A step that leaves |F| above this fraction of its value before makes the next step fresh."""
STEPS_PER_JACOBIAN = 4
"""Steps allowed per Jacobian of the budget (chord steps included)."""


@dataclass
class NewtonResult:
    """Per element: the last iterate z (B, N); converged; stopped_at_boundary (the caller's
    boundary test said to stop); iterations (Jacobians formed); and LU factors (lu, pivots) of
    the last Jacobian formed (invalid, all zero, where `factored` is False)."""

    z: torch.Tensor
    converged: torch.Tensor
    stopped_at_boundary: torch.Tensor
    iterations: torch.Tensor
    lu: torch.Tensor
    pivots: torch.Tensor
    factored: torch.Tensor


def factor_buffer(batch: int, size: int, like: torch.Tensor) -> torch.Tensor:
    """Zeros for `batch` LU factors of size x size, laid out as torch.linalg.lu_factor returns
    them (column-major): lu_solve copies factors stored otherwise (measured at N = 621: 2.1 ms
    against 0.3 ms per solve)."""
    return like.new_zeros(batch, size, size).mT


def _merit(F: torch.Tensor) -> torch.Tensor:
    return (F * F).sum(-1)


def _line_search(
    fun: Callable[..., tuple[torch.Tensor, torch.Tensor]],
    z: torch.Tensor,
    step: torch.Tensor,
    reference: torch.Tensor,
    theta: tuple[torch.Tensor, ...],
    searching: torch.Tensor,
    full_step_only: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per element, the largest fraction 2^-j (j < MAX_STEP_HALVINGS; only j = 0 where
    `full_step_only`) of the step to an admissible point with sufficient decrease of |F|^2;
    (fraction, found, full step inadmissible, F there). The full step is tried first (near the
    solution it is always taken); where it fails, 1/2 and 1/4 in one batched evaluation, then
    the other fractions in another (a damped step mostly takes 1/2 or 1/4: evaluating all nine
    at once cost 15% of a cold solve at n = 20, m = 10)."""
    count = len(z)
    found = torch.zeros(count, dtype=torch.bool, device=z.device)
    best = torch.zeros(count, dtype=z.dtype, device=z.device)
    F_best = torch.zeros_like(z)
    full_step_cut = torch.zeros_like(found)
    halvings = 0.5 ** torch.arange(MAX_STEP_HALVINGS, dtype=z.dtype, device=z.device)
    for fractions in (halvings[:1], halvings[1:3], halvings[3:]):
        elements = torch.nonzero(searching & ~found & ~(full_step_only & (fractions[0] < 1)))[:, 0]
        if len(elements) == 0:
            break
        trials = z[elements][None] + fractions[:, None, None] * step[elements][None]  # (J, S, N)
        flat = trials.reshape(-1, z.shape[-1])
        th = tuple(_rows(t, elements) for t in theta)
        if len(fractions) > 1:
            th = tuple(t.expand(len(fractions), *t.shape).reshape(-1, *t.shape[1:]) for t in th)
        F_trials, inside = fun(flat, *th)
        target = ((1 - 2 * SUFFICIENT_DECREASE * fractions[:, None]) * reference[elements][None]).reshape(-1)
        ok = (inside & (_merit(F_trials) <= target)).reshape(len(fractions), len(elements))
        if len(fractions) == 1:
            full_step_cut[elements] = ~inside
        first = torch.argmax(ok.to(torch.int8), dim=0)  # the largest acceptable fraction
        any_ok = ok.any(dim=0)
        found[elements] = any_ok
        best[elements] = torch.where(any_ok, fractions[first], 0.0)
        chosen = F_trials.reshape(len(fractions), len(elements), -1)[first, torch.arange(len(elements))]
        F_best[elements] = torch.where(any_ok[:, None], chosen, 0.0)
    return best, found, full_step_cut, F_best


def solve(
    fun: Callable[..., tuple[torch.Tensor, torch.Tensor]],
    residual_and_jacobian: Callable[..., tuple[torch.Tensor, torch.Tensor]],
    z0: torch.Tensor,
    theta: tuple[torch.Tensor, ...],
    *,
    tolerance: float,
    max_iterations: int,
    stop_at_boundary: Callable[..., torch.Tensor] | None = None,
    factors: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> NewtonResult:
    """Damped Newton from z0 on fun(z, *theta) = 0, batched over the first dimension, forming at
    most `max_iterations` Jacobians per element; residual_and_jacobian(z, *theta) -> (F, dF/dz).

    fun(z, *theta) -> (F, inside): the residual and, per element, whether z is in the region the
    iterates must stay in (z0 must be in it).
    stop_at_boundary(z, *theta) -> (B,) bool, optional: asked after two fresh Newton steps in a
    row whose full step left the admissible region; where True, the element stops there (for a
    caller that continues on another system).
    factors: optional (lu, pivots, usable) from a nearby problem, for chord steps from z0 where
    `usable`.
    """
    batch, size = z0.shape
    z = z0.clone()
    lu = factor_buffer(batch, size, z)
    pivots = torch.zeros(batch, size, dtype=torch.int32, device=z.device)
    factored = torch.zeros(batch, dtype=torch.bool, device=z.device)
    if factors is not None:
        usable = factors[2]
        lu[usable], pivots[usable], factored[usable] = factors[0][usable], factors[1][usable], True
    needs_jacobian = ~factored
    fresh = torch.zeros_like(factored)  # the factors are those of the Jacobian at the current z
    F = torch.zeros_like(z)
    known = torch.zeros_like(factored)  # F holds fun(z)
    converged = torch.zeros_like(factored)
    at_boundary = torch.zeros_like(factored)
    iterations = torch.zeros(batch, dtype=torch.int64, device=z.device)
    cut_streak = torch.zeros(batch, dtype=torch.int64, device=z.device)
    history = torch.zeros(batch, MERIT_MEMORY, dtype=z.dtype, device=z.device)
    singular = torch.zeros_like(factored)
    J = None
    active = torch.arange(batch, device=z.device)
    for _ in range(STEPS_PER_JACOBIAN * max_iterations):
        active = active[~(needs_jacobian[active] & (iterations[active] >= max_iterations))]
        if active.numel() == 0:
            break
        wanting = active[needs_jacobian[active]]
        if len(wanting):
            F[wanting], J = residual_and_jacobian(z[wanting], *(_rows(t, wanting) for t in theta))
            lu_w, pivots_w, info = torch.linalg.lu_factor_ex(J)
            if len(wanting) == batch:  # the factors are large: no copy where all are new
                lu, pivots = lu_w, pivots_w
            else:
                lu[wanting], pivots[wanting] = lu_w, pivots_w
            factored[wanting], singular[wanting] = info == 0, info != 0
            known[wanting], fresh[wanting], needs_jacobian[wanting] = True, True, False
            iterations[wanting] += 1
        unknown = active[~known[active]]
        if len(unknown):
            F[unknown], known[unknown] = fun(z[unknown], *(_rows(t, unknown) for t in theta))[0], True

        th = tuple(_rows(t, active) for t in theta)
        za, Fa, fresh_a = z[active], F[active], fresh[active]
        small = _small(Fa, za, tolerance)
        done = small & fresh_a
        step = _step(_rows(lu, active), _rows(pivots, active), singular[active], J, Fa, wanting, active)
        history[active] = torch.cat([history[active][:, 1:], _merit(Fa)[:, None]], dim=1)
        # Fresh factors: the damped Newton step. Stale ones: the full chord step only. A small
        # residual at stale factors first gets a fresh Jacobian (done needs the factors there).
        fraction, accepted, full_step_cut, F_new = _line_search(
            fun, za, step, history[active].amax(dim=1), th, ~small, ~fresh_a
        )
        z[active] = torch.where(accepted[:, None], za + fraction[:, None] * step, za)
        z[active[done]] = za[done] + step[done]
        F[active] = torch.where(accepted[:, None], F_new, Fa)
        known[active[done]] = False
        contracting = accepted & (fraction == 1) & (_merit(F_new) <= CHORD_CONTRACTION**2 * _merit(Fa))
        # A point that is already converged needs the Jacobian there (for the caller's
        # backward pass) before it counts as done: ask for it now, not after one more pass.
        arrived = accepted & _small(F_new, z[active], tolerance)
        needs_jacobian[active] = ~contracting | arrived | singular[active]
        fresh[active] = False
        converged[active] = done
        cut_streak[active] = torch.where(
            fresh_a, torch.where(full_step_cut, cut_streak[active] + 1, 0), cut_streak[active]
        )
        leaving = done | (fresh_a & ~small & ~accepted)
        if stop_at_boundary is not None:
            streak = (cut_streak[active] >= 2) & ~leaving
            if bool(streak.any()):
                boundary = torch.zeros_like(streak)
                boundary[streak] = stop_at_boundary(z[active][streak], *(t[streak] for t in th))
                at_boundary[active] = boundary
                leaving |= boundary
        active = active[~leaving]
    return NewtonResult(z, converged, at_boundary, iterations, lu, pivots, factored & ~singular)


def _small(F: torch.Tensor, z: torch.Tensor, tolerance: float) -> torch.Tensor:
    return F.abs().amax(-1) <= tolerance * (1 + z.abs().amax(-1))


def _rows(tensor: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """tensor[rows] for sorted distinct rows, without a copy when they are all of them."""
    return tensor if len(rows) == len(tensor) else tensor[rows]


def _step(
    lu: torch.Tensor,
    pivots: torch.Tensor,
    singular: torch.Tensor,
    J: torch.Tensor | None,
    F: torch.Tensor,
    wanting: torch.Tensor,
    active: torch.Tensor,
) -> torch.Tensor:
    """-J^-1 F with the current factors; by the pseudo-inverse of the Jacobian just formed where
    it is singular."""
    step: torch.Tensor = -torch.linalg.lu_solve(lu, pivots, F[..., None])[..., 0]
    if bool(singular.any()):
        rows = torch.nonzero(singular)[:, 0]
        in_wanting = torch.searchsorted(wanting, active[rows])
        # A singular element's Jacobian was formed in this step (it always asks for one): J is set.
        step[rows] = -(torch.linalg.pinv(cast(torch.Tensor, J)[in_wanting]) @ F[rows][..., None])[..., 0]
    return step
