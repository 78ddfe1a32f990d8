"""The robust bound of a fixed gain, by Newton on its optimality conditions, compiled: the value of
the robust program with K fixed (`robustlqr.assessment.worst_case_bound`'s program), with a
certificate, for one problem at a time.

With K fixed the program's unknowns are W and lambda, and its optimality conditions are those of
regime 1 of the full program (`robust_kkt`) without the rows for K: the stationarity in W
(L^T S L = 0), the covariance equation for W and the zero gap, in the unknowns (W, P, lambda).
A zero of them with W > 0, lambda D - Xi > 0, P >= 0, the LMI M >= 0 and the primal and dual
values equal is primal and dual feasible with no gap, so its value trace(P) is the program's
optimum: the same proof as the layer's certificate, less the condition on K. Where the fixed
gain does not stabilise the nominal model, which is in the set, the program is infeasible and
the bound is +inf (then W >= A_cl W A_cl^T + I, which M >= 0 implies, has no solution). Where
Newton finds no certified point (the optimum on the boundary lambda D - Xi singular, or a start
Newton cannot leave), the caller solves the SDP.

Every function takes K (m, n), mu (n, n+m), D (n+m, n+m), Q (n, n), R (m, m), float64.
"""

import numpy as np

from robustlqr.layers import _kernel_lapack, _kernel_regular
from robustlqr.layers._kernel_cache import kernel
from robustlqr.layers._newton import MAX_STEP_HALVINGS, SUFFICIENT_DECREASE
from robustlqr.layers.robust_kkt import DEFINITENESS_TOLERANCE

MAX_ITERATIONS = 30
TOLERANCE = 1e-11
START_MARGIN = 5.0
MAX_LAMBDA_DOUBLINGS = 60


@kernel
def _full(y, K):
    """The full program's regime-1 unknowns z = (K, W, P, lambda) from y = (W, P, lambda)."""
    m, n = K.shape
    z = np.empty(m * n + len(y))
    z[: m * n] = K.copy().reshape(m * n)
    z[m * n :] = y
    return z


@kernel
def _residual(y, K, mu, D, Q, R):
    """(F, admissible): the fixed-gain residual where y is admissible (W > 0, lambda D - Xi > 0)."""
    mn = K.shape[0] * K.shape[1]
    z = _full(y, K)
    if not _kernel_regular.admissible(z, mu, D, Q, R):
        return np.full(len(y), np.nan), False
    return _kernel_regular.residual(z, mu, D, Q, R)[mn:].copy(), True


@kernel
def _lyapunov(A, C):
    """X with X = A X A^T + C (A stable), by the Kronecker form (row-major vec)."""
    n = A.shape[0]
    system = np.eye(n * n) - np.kron(A, A)
    return np.linalg.solve(system, C.copy().reshape(n * n)).reshape(n, n)


@kernel
def _start(K, mu, D, Q, R):
    """y at the fixed gain's nominal start: W = (1 + lambda) x the nominal closed loop's
    stationary covariance, P its cost-to-go, lambda as `_robust_newton.nominal_parts` and
    `start_at_margin` choose it for the full program."""
    n = Q.shape[0]
    t = n * (n + 1) // 2
    A_cl = mu[:, :n] + np.ascontiguousarray(mu[:, n:]) @ K
    W = _lyapunov(A_cl, np.eye(n))
    P = _lyapunov(np.ascontiguousarray(A_cl.T), Q + K.T @ R @ K)
    L = _kernel_regular.stacked_gain(K, n)
    Xi = L @ W @ L.T
    c = np.sqrt(max(np.sum(P * (mu @ Xi @ np.linalg.solve(D, Xi @ mu.T))) / np.trace(P), 0.0))
    half_inverse, _ = _kernel_lapack.inverse(np.linalg.cholesky(D))
    spread_matrix = half_inverse @ Xi @ half_inverse.T
    spread = _kernel_lapack.symmetric_eigenvalues((spread_matrix + spread_matrix.T) / 2)[-1]
    lam = max(c, START_MARGIN * spread)
    W = (1 + lam) * W
    Xi = L @ W @ L.T
    for _ in range(MAX_LAMBDA_DOUBLINGS):
        if _kernel_lapack.positive_definite(lam * D - Xi):
            break
        lam = 2 * lam
    y = np.empty(2 * t + 1)
    _kernel_regular.pack_upper(W, y[:t])
    _kernel_regular.pack_upper(P, y[t : 2 * t])
    y[2 * t] = lam
    return y


@kernel
def _certified(y, K, mu, D, Q, R):
    """The certificate of the module docstring at y."""
    n = Q.shape[0]
    z = _full(y, K)
    if not np.all(np.isfinite(z)):
        return False
    F, admissible = _residual(y, K, mu, D, Q, R)
    if not admissible:
        return False
    _, W, P, lam = _kernel_regular.unknowns(z, n, K.shape[0])
    L = _kernel_regular.stacked_gain(K, n)
    Xi = L @ W @ L.T
    tol = DEFINITENESS_TOLERANCE
    primal_cost = np.sum(Q * Xi[:n, :n]) + np.sum(R * Xi[n:, n:])
    dual_cost = np.trace(P)
    return (
        np.max(np.abs(F)) <= 1e-9 * (1 + np.max(np.abs(y)))
        and _kernel_regular.min_eigenvalue_relative(W, 0) > tol
        and _kernel_regular.min_eigenvalue_relative(lam * D - Xi, 0) > tol
        and _kernel_regular.min_eigenvalue_relative(P, 0) >= -tol
        and _kernel_regular.min_eigenvalue_relative(_kernel_regular.lmi_matrix(mu, D, Xi, lam), 0) >= -tol
        and abs(primal_cost - dual_cost) <= 1e-9 * abs(dual_cost)
    )


@kernel
def bound(K, mu, D, Q, R):
    """(value, certified): the fixed gain's robust bound (sigma = 1), +inf where the gain does not
    stabilise the nominal model; certified False where Newton found no certified point."""
    n = Q.shape[0]
    mn = K.shape[0] * K.shape[1]
    A_cl = mu[:, :n] + np.ascontiguousarray(mu[:, n:]) @ K
    if np.max(np.abs(np.linalg.eigvals(A_cl.astype(np.complex128)))) >= 1.0:
        return np.inf, True
    y = _start(K, mu, D, Q, R)
    F, admissible = _residual(y, K, mu, D, Q, R)
    if not admissible:
        return np.nan, False
    for _ in range(MAX_ITERATIONS):
        if np.max(np.abs(F)) <= TOLERANCE * (1 + np.max(np.abs(y))):
            break
        _, J_full = _kernel_regular.jacobian(_full(y, K), mu, D, Q, R)
        J = np.ascontiguousarray(J_full[mn:, mn:])
        lu = np.empty_like(J)
        pivots = np.empty(len(y), np.int32)
        if not (np.all(np.isfinite(J)) and _kernel_lapack.lu_factor(J, lu, pivots)):
            return np.nan, False
        step = -_kernel_lapack.lu_solve(lu, pivots, F)
        # Damped: the largest 2^-j of the step to an admissible point with sufficient decrease.
        merit = np.sum(F * F)
        fraction = 1.0
        accepted = False
        for _ in range(MAX_STEP_HALVINGS):
            F_trial, inside = _residual(y + fraction * step, K, mu, D, Q, R)
            if inside and np.sum(F_trial * F_trial) <= (1 - 2 * SUFFICIENT_DECREASE * fraction) * merit:
                accepted = True
                break
            fraction *= 0.5
        if not accepted:
            return np.nan, False
        y = y + fraction * step
        F = F_trial
    if not _certified(y, K, mu, D, Q, R):
        return np.nan, False
    t = n * (n + 1) // 2
    return np.sum(np.diag(_kernel_regular.unpack_symmetric(y[t : 2 * t], n))), True


@kernel
def bounds(K, mu, D, Q, R):
    """`bound` for each element of a batch: (values, certified)."""
    count = len(K)
    values = np.empty(count)
    certified = np.zeros(count, np.bool_)
    for b in range(count):
        values[b], certified[b] = bound(K[b], mu[b], D[b], Q[b], R[b])
    return values, certified
