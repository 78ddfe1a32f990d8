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

import numpy as np

from robustlqr.layers import _kernel_lapack, _kernel_regular, _kernel_singular
from robustlqr.layers._kernel_cache import kernel
from robustlqr.layers._newton import (
    CHORD_CONTRACTION,
    MAX_STEP_HALVINGS,
    MERIT_MEMORY,
    STEPS_PER_JACOBIAN,
    SUFFICIENT_DECREASE,
)
from robustlqr.layers.robust_kkt import REGULAR, SINGULAR


@kernel
def _singular_admissible(z, n, m):
    """Whether z is where regime-2 Newton keeps its iterates: W > 0 and lambda > 0."""
    _, W, _, lam = _kernel_regular.unknowns(z, n, m)
    return lam > 0 and _kernel_lapack.positive_definite(W)


@kernel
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


@kernel
def _jacobian(regime, z, mu, D, Q, R):
    if regime == REGULAR:
        return _kernel_regular.jacobian(z, mu, D, Q, R)
    return _kernel_singular.singular_jacobian(z, mu, D, Q, R)


@kernel
def near_singular(z, mu, D, Q, R, ratio):
    """Regime 1: 1 - lambda_max(D^-1 Xi) / lambda < ratio (`_robust_newton._near_singular`)."""
    n, m = Q.shape[0], R.shape[0]
    K, W, _, lam = _kernel_regular.unknowns(z, n, m)
    L = _kernel_regular.stacked_gain(K, n)
    half_inverse, _ = _kernel_lapack.inverse(np.linalg.cholesky(D))
    spread = half_inverse @ (L @ W @ L.T) @ half_inverse.T
    largest = _kernel_lapack.symmetric_eigenvalues((spread + spread.T) / 2)[-1]
    return 1 - largest / lam < ratio


@kernel
def _merit(F):
    return np.sum(F * F)


@kernel
def _small(F, z, tolerance):
    return np.max(np.abs(F)) <= tolerance * (1 + np.max(np.abs(z)))


@kernel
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


@kernel
def _step(lu, pivots, singular, J, F):
    """-J^-1 F with the current factors; by the pseudo-inverse of J where it is singular."""
    if not singular:
        return -_kernel_lapack.lu_solve(lu, pivots, F)
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(F))):
        return np.full(len(F), np.nan)
    return -(np.linalg.pinv(J) @ F)


@kernel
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


@kernel
def _certify(regime, z, mu, D, Q, R):
    if regime == REGULAR:
        return _kernel_regular.certify(z, mu, D, Q, R)
    return _kernel_singular.certify(z, mu, D, Q, R)


@kernel
def _with_fitted_duals(z, mu, D, Q, R):
    """Regime-2 z with its dual unknowns (P, p, tau) the least-squares solution of the dual
    equations given the primal ones (`_robust_newton.with_fitted_duals`)."""
    n, m = Q.shape[0], R.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    rows = np.concatenate((np.arange(mn + t), np.array([mn + 2 * t])))
    columns = np.concatenate(
        (np.arange(mn + t, mn + 2 * t), np.arange(mn + 2 * t + 1 + n, mn + 2 * t + 2 + 2 * n))
    )
    z = z.copy()
    z[columns] = 0.0
    F, J = _kernel_singular.singular_jacobian(z, mu, D, Q, R)
    A = np.empty((len(rows), len(columns)))
    for i in range(len(rows)):
        for j in range(len(columns)):
            A[i, j] = J[rows[i], columns[j]]
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(F))):
        z[columns] = np.nan
        return z
    # torch.linalg.pinv's cutoff: the largest dimension times the machine epsilon
    cutoff = max(A.shape[0], A.shape[1]) * np.finfo(np.float64).eps
    z[columns] = -(np.linalg.pinv(A, cutoff) @ F[rows])
    return z


@kernel
def _switch_to_singular(z, mu, D, Q, R):
    """Regime-2 unknowns from a regime-1 iterate near the boundary
    (`_robust_newton.switch_to_singular`)."""
    n, m = Q.shape[0], R.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    K, W, _, lam = _kernel_regular.unknowns(z, n, m)
    L = _kernel_regular.stacked_gain(K, n)
    block = lam * D - L @ W @ L.T
    start = np.zeros(mn + 2 * t + 2 + 2 * n)  # regime 2's unknowns: K, W, P, lambda, x, p, tau
    if not np.all(np.isfinite(block)):
        start[:] = np.nan
        return start
    _, vectors = np.linalg.eigh(block)
    g = np.ascontiguousarray(vectors[:, 0])
    if g[np.argmax(np.abs(g))] < 0:  # the sign `_robust_newton.switch_to_singular` takes
        g = -g
    v = g / np.sqrt(g @ (D @ g))
    x = (D @ v)[:n]
    start[: mn + t] = z[: mn + t]  # K and W
    start[mn + 2 * t] = lam
    start[mn + 2 * t + 1 : mn + 2 * t + 1 + n] = x
    return _with_fitted_duals(start, mu, D, Q, R)


@kernel
def _attempt_in(regime, z0, mu, D, Q, R, tolerance, budget, boundary_ratio, lu, pivots, factored):
    """Newton in one regime from z0 (`_solve_one`), then the certificate; where Newton's end is
    not certified but z0 is, z0 with the factors of the Jacobian there
    (`_robust_newton._keep_certified_starts`). Returns (certified, z, Jacobians formed)."""
    ratio = boundary_ratio if regime == REGULAR else 0.0
    z, _, _, iterations, factored = _solve_one(
        regime, z0, mu, D, Q, R, tolerance, budget, ratio, lu, pivots, factored
    )
    if factored and _certify(regime, z, mu, D, Q, R):
        return True, z, iterations
    if _certify(regime, z0, mu, D, Q, R):
        _, J = _jacobian(regime, z0, mu, D, Q, R)
        if _kernel_lapack.lu_factor(J, lu, pivots):
            return True, z0.copy(), iterations
    return False, z, iterations


@kernel
def _attempt(regime, z0, mu, D, Q, R, tolerance, budgets, boundary_ratio, factored, out):
    """One element's attempt (`_robust_newton.solve`'s `attempt`): Newton in `regime` from z0
    (chord steps with the factors in out's buffers where `factored`), and where regime 1 ends
    uncertified near its boundary, on in regime 2 from the switch. The certified unknowns and
    the factors there go into `out` = (z1, z2, lu1, pivots1, lu2, pivots2), this element's rows.
    Returns (the regime certified or 0, Jacobians formed)."""
    z1, z2, lu1, pivots1, lu2, pivots2 = out
    if regime == REGULAR:
        certified, z, iterations = _attempt_in(
            REGULAR, z0, mu, D, Q, R, tolerance, budgets[0], boundary_ratio, lu1, pivots1, factored
        )
        if certified:
            z1[:] = z
            return REGULAR, iterations
        if not near_singular(z, mu, D, Q, R, boundary_ratio):
            return 0, iterations
        z0 = _switch_to_singular(z, mu, D, Q, R)
        factored = False
    else:
        iterations = 0
    certified, z, more = _attempt_in(
        SINGULAR, z0, mu, D, Q, R, tolerance, budgets[1], boundary_ratio, lu2, pivots2, factored
    )
    if certified:
        z2[:] = z
        return SINGULAR, iterations + more
    return 0, iterations + more


@kernel
def solve_warm(
    regimes, z1, z2, factored, mu, D, Q, R, tolerance, budgets, boundary_ratio, out, solved, iterations
):
    """The warm attempts: each element b with regimes[b] != 0 starts from its row of z1 or z2 (the
    previous solution's unknowns) where that is admissible, with the previous factors in out's
    buffers where factored[b]. Fills solved (the regime certified), iterations and `out`;
    returns which elements were tried (the others start cold)."""
    tried = np.zeros(len(regimes), np.bool_)
    for b in range(len(regimes)):
        regime = regimes[b]
        if regime == 0:
            continue
        z0 = z1[b] if regime == REGULAR else z2[b]
        if regime == REGULAR:
            admissible = _kernel_regular.admissible(z0, mu[b], D[b], Q[b], R[b])
        else:
            admissible = _singular_admissible(z0, Q.shape[1], R.shape[1])
        if not admissible:
            continue
        tried[b] = True
        rows = (out[0][b], out[1][b], out[2][b], out[3][b], out[4][b], out[5][b])
        solved[b], iterations[b] = _attempt(
            regime, z0.copy(), mu[b], D[b], Q[b], R[b], tolerance, budgets, boundary_ratio, factored[b], rows
        )
    return tried


@kernel
def _start_at_margin(K, P, W, c, spread, margin, D, doublings):
    """Regime-1 unknowns of the nominal start with the given margin
    (`_robust_newton.start_at_margin`), from the nominal gain K, cost-to-go P and stationary
    covariance W and the scales c and spread."""
    n, m = W.shape[0], K.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    lam = max(c, margin * spread)
    W = (1 + lam) * W
    L = _kernel_regular.stacked_gain(K, n)
    Xi = L @ W @ L.T
    for _ in range(doublings):
        if _kernel_lapack.positive_definite(lam * D - Xi):
            break
        lam = 2 * lam
    z = np.empty(mn + 2 * t + 1)
    z[:mn] = K.copy().reshape(mn)
    _kernel_regular.pack_upper(W, z[mn : mn + t])
    _kernel_regular.pack_upper(P, z[mn + t : mn + 2 * t])
    z[mn + 2 * t] = lam
    return z


@kernel
def solve_cold(
    elements,
    K,
    P,
    W,
    c,
    spread,
    margins,
    doublings,
    mu,
    D,
    Q,
    R,
    tolerance,
    budgets,
    boundary_ratio,
    out,
    solved,
    iterations,
):
    """The cold attempts of the given elements, from the nominal start at each margin in turn
    until one is certified; K, P, W, c, spread: the nominal start's parts, one row per element
    (`_robust_newton.nominal_parts`). Fills solved, iterations and `out` as `solve_warm`."""
    for e in range(len(elements)):
        b = elements[e]
        rows = (out[0][b], out[1][b], out[2][b], out[3][b], out[4][b], out[5][b])
        for margin in margins:
            z0 = _start_at_margin(K[e], P[e], W[e], c[e], spread[e], margin, D[b], doublings)
            regime, spent = _attempt(
                REGULAR, z0, mu[b], D[b], Q[b], R[b], tolerance, budgets, boundary_ratio, False, rows
            )
            iterations[b] += spent
            if regime != 0:
                solved[b] = regime
                break
