"""`_newton.solve` for the robust program, compiled: the same damped Newton with chord steps and
the same non-monotone line search, one problem at a time in a loop numba compiles, on the
residuals and Jacobians of `_kernel_regular` and `_kernel_singular`. It is the layer's path on
the CPU in float64; the torch path (`_newton`, on `robust_kkt`) stays for other devices and
dtypes and is the reference (tests hold the two equal, element by element, on the problems the
layer is compared with the SDP on).

Why: each element's system is small (22 unknowns for n = m = 3) and torch dispatches each of
the Jacobian's hundreds of operations from Python, for the whole batch, while a slow tail of
elements keeps the batch iterating. Compiled, an element costs its arithmetic (measured at
n = m = 3: a Jacobian 23 us here against 1.9 ms for torch's, whatever the batch).

The LU factors are LAPACK's (`_kernel_lapack`), in torch.linalg.lu_factor's layout, so the
backward pass solves with them as it does with torch's.
"""

import numba
import numpy as np
import torch

from robustlqr.layers import _kernel_lapack, _kernel_regular, _kernel_singular, robust_kkt
from robustlqr.layers._newton import (
    CHORD_CONTRACTION,
    MAX_STEP_HALVINGS,
    MERIT_MEMORY,
    STEPS_PER_JACOBIAN,
    SUFFICIENT_DECREASE,
    NewtonResult,
)
from robustlqr.layers.robust_kkt import REGULAR, SINGULAR


@numba.njit(cache=True)
def _singular_admissible(z, n, m):
    """Whether z is where regime-2 Newton keeps its iterates: W > 0 and lambda > 0."""
    _, W, _, lam = _kernel_regular.unknowns(z, n, m)
    return lam > 0 and _kernel_lapack.positive_definite(W)


@numba.njit(cache=True)
def _residual(regime, z, mu, D, Q, R):
    """(F, admissible): F is only computed where z is admissible (the line search needs no
    other), and left NaN elsewhere."""
    if regime == REGULAR:
        if not _kernel_regular.admissible(z, mu, D, Q, R):
            return np.full(len(z), np.nan), False
        return _kernel_regular.residual(z, mu, D, Q, R), True
    if not _singular_admissible(z, Q.shape[0], R.shape[0]):
        return np.full(len(z), np.nan), False
    return _kernel_singular.singular_residual(z, mu, D, Q, R), True


@numba.njit(cache=True)
def _jacobian(regime, z, mu, D, Q, R):
    if regime == REGULAR:
        return _kernel_regular.jacobian(z, mu, D, Q, R)
    return _kernel_singular.singular_jacobian(z, mu, D, Q, R)


@numba.njit(cache=True)
def near_singular(z, mu, D, Q, R, ratio):
    """Regime 1: 1 - lambda_max(D^-1 Xi) / lambda < ratio (`_robust_newton._near_singular`)."""
    n, m = Q.shape[0], R.shape[0]
    K, W, _, lam = _kernel_regular.unknowns(z, n, m)
    L = _kernel_regular.stacked_gain(K, n)
    half_inverse, _ = _kernel_lapack.inverse(np.linalg.cholesky(D))
    spread = half_inverse @ (L @ W @ L.T) @ half_inverse.T
    largest = _kernel_lapack.symmetric_eigenvalues((spread + spread.T) / 2)[-1]
    return 1 - largest / lam < ratio


@numba.njit(cache=True)
def _merit(F):
    return np.sum(F * F)


@numba.njit(cache=True)
def _small(F, z, tolerance):
    return np.max(np.abs(F)) <= tolerance * (1 + np.max(np.abs(z)))


@numba.njit(cache=True)
def _line_search(regime, z, step, reference, mu, D, Q, R, full_step_only):
    """(fraction, found, full step inadmissible, F there): the largest fraction 2^-j
    (j < MAX_STEP_HALVINGS; only j = 0 where `full_step_only`) of the step to an admissible
    point with sufficient decrease of |F|^2 below `reference` (`_newton._line_search`)."""
    fraction = 1.0
    full_step_cut = False
    for j in range(MAX_STEP_HALVINGS):
        if j > 0 and full_step_only:
            break
        F, inside = _residual(regime, z + fraction * step, mu, D, Q, R)
        if j == 0:
            full_step_cut = not inside
        if inside and _merit(F) <= (1 - 2 * SUFFICIENT_DECREASE * fraction) * reference:
            return fraction, True, full_step_cut, F
        fraction *= 0.5
    return 0.0, False, full_step_cut, np.zeros_like(z)


@numba.njit(cache=True)
def _step(lu, pivots, singular, J, F):
    """-J^-1 F with the current factors; by the pseudo-inverse of J where it is singular."""
    if not singular:
        return -_kernel_lapack.lu_solve(lu, pivots, F)
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(F))):
        return np.full(len(F), np.nan)
    return -(np.linalg.pinv(J) @ F)


@numba.njit(cache=True)
def _solve_one(regime, z0, mu, D, Q, R, tolerance, max_iterations, boundary_ratio, lu, pivots, factored):
    """Damped Newton for one element (`_newton.solve`'s per-element logic, in the same order);
    `lu`, `pivots` hold usable factors for chord steps where `factored` and are overwritten with
    the last Jacobian's. boundary_ratio > 0: stop at regime 1's boundary (`near_singular`).
    Returns (z, converged, at_boundary, iterations, factored)."""
    z = z0.copy()
    size = len(z)
    needs_jacobian = not factored
    fresh = False
    known = False
    F = np.zeros(size)
    J = np.zeros((size, size))
    singular = False
    iterations = 0
    cut_streak = 0
    history = np.zeros(MERIT_MEMORY)
    for _ in range(STEPS_PER_JACOBIAN * max_iterations):
        if needs_jacobian:
            if iterations >= max_iterations:
                break
            F, J = _jacobian(regime, z, mu, D, Q, R)
            factored = _kernel_lapack.lu_factor(J, lu, pivots)
            singular = not factored
            known, fresh, needs_jacobian = True, True, False
            iterations += 1
        if not known:
            F, _ = _residual(regime, z, mu, D, Q, R)
            known = True
        small = _small(F, z, tolerance)
        done = small and fresh
        step = _step(lu, pivots, singular, J, F)
        history[:-1] = history[1:]
        history[-1] = _merit(F)
        accepted = False
        fraction = 0.0
        full_step_cut = False
        F_new = F
        if not small:
            fraction, accepted, full_step_cut, F_new = _line_search(
                regime, z, step, np.max(history), mu, D, Q, R, not fresh
            )
        z_before, F_before = z, F
        if done:
            z = z_before + step
            known = False
        elif accepted:
            z = z_before + fraction * step
            F = F_new
        contracting = (
            accepted and fraction == 1.0 and _merit(F_new) <= CHORD_CONTRACTION**2 * _merit(F_before)
        )
        arrived = accepted and _small(F_new, z, tolerance)
        needs_jacobian = (not contracting) or arrived or singular
        was_fresh = fresh
        fresh = False
        if done:
            return z, True, False, iterations, factored
        if was_fresh:
            cut_streak = cut_streak + 1 if full_step_cut else 0
            if not accepted:
                return z, False, False, iterations, factored
        if boundary_ratio > 0 and cut_streak >= 2 and near_singular(z, mu, D, Q, R, boundary_ratio):
            return z, False, True, iterations, factored
    return z, False, False, iterations, factored


@numba.njit(cache=True)
def _certify(regime, z, mu, D, Q, R):
    if regime == REGULAR:
        return _kernel_regular.certify(z, mu, D, Q, R)
    return _kernel_singular.certify(z, mu, D, Q, R)


@numba.njit(cache=True)
def _solve_all(regime, z0, mu, D, Q, R, tolerance, max_iterations, boundary_ratio, lu, pivots, factored):
    """`_solve_one` for each element, then its certificate (`robust_kkt.certify`)."""
    batch = len(z0)
    z = np.empty_like(z0)
    converged = np.zeros(batch, np.bool_)
    at_boundary = np.zeros(batch, np.bool_)
    certified = np.zeros(batch, np.bool_)
    iterations = np.zeros(batch, np.int64)
    for b in range(batch):
        z[b], converged[b], at_boundary[b], iterations[b], factored[b] = _solve_one(
            regime,
            z0[b],
            mu[b],
            D[b],
            Q[b],
            R[b],
            tolerance,
            max_iterations,
            boundary_ratio,
            lu[b],
            pivots[b],
            factored[b],
        )
        certified[b] = factored[b] and _certify(regime, z[b], mu[b], D[b], Q[b], R[b])
    return z, converged, at_boundary, iterations, certified


def solve(
    regime: int,
    z0: torch.Tensor,
    theta: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    *,
    tolerance: float,
    max_iterations: int,
    boundary_ratio: float | None = None,
    factors: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> tuple[NewtonResult, torch.Tensor]:
    """`_newton.solve` on the robust program's system in `regime` (CPU, float64), from z0 on
    theta = (mu, D, Q, R), and whether each result is certified (`robust_kkt.certify`, with
    factors of the Jacobian there); with `boundary_ratio`, regime-1 elements stop at the
    boundary as `_robust_newton._near_singular` says; `factors` (lu, pivots, usable) for chord
    steps."""
    batch, size = z0.shape
    arrays = [t.detach().contiguous().numpy() for t in theta]
    lu = np.zeros((batch, size, size))
    pivots = np.zeros((batch, size), np.int32)
    factored = np.zeros(batch, np.bool_)
    if factors is not None:
        usable = factors[2].numpy()
        lu[usable] = factors[0][factors[2]].mT.numpy()
        pivots[usable] = factors[1][factors[2]].numpy()
        factored[usable] = True
    z, converged, at_boundary, iterations, certified = _solve_all(
        regime,
        z0.detach().contiguous().numpy(),
        *arrays,
        tolerance,
        max_iterations,
        0.0 if boundary_ratio is None else boundary_ratio,
        lu,
        pivots,
        factored,
    )
    result = NewtonResult(
        z=torch.from_numpy(z),
        converged=torch.from_numpy(converged),
        stopped_at_boundary=torch.from_numpy(at_boundary),
        iterations=torch.from_numpy(iterations),
        lu=torch.from_numpy(lu).mT,
        pivots=torch.from_numpy(pivots),
        factored=torch.from_numpy(factored),
    )
    return result, torch.from_numpy(certified)


def compile_kernels() -> None:
    """Compile the kernel for both regimes, or load it from numba's on-disk cache (beside these
    modules, or in the user's cache directory where that is not writable): compiling takes about
    a minute on a 2-core machine, which setup and a worker's start pay, not a user's first fit.
    Loading from the cache takes about a second."""
    n = m = 1
    theta = (
        torch.tensor([[[0.5, 1.0]]], dtype=torch.float64),
        torch.eye(n + m, dtype=torch.float64)[None],
        torch.eye(n, dtype=torch.float64)[None],
        torch.eye(m, dtype=torch.float64)[None],
    )
    for regime in (REGULAR, SINGULAR):
        z0 = torch.zeros(1, robust_kkt.size(n, m, regime), dtype=torch.float64)
        solve(regime, z0, theta, tolerance=1e-11, max_iterations=1, boundary_ratio=1e-2)
