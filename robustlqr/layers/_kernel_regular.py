"""The regime-1 residual of the robust program and its Jacobian, compiled, for one problem: the
same functions as `robust_kkt.residual` and `robust_kkt.regular_jacobian` (which derive them and
are the reference: a test holds the two equal), on numpy arrays, without torch's cost per
operation. The packing of the unknowns z and the order of the residual's rows are
`robust_kkt`'s.

Every function takes z (N,), mu (n, n+m), D (n+m, n+m), Q (n, n), R (m, m), float64.
"""

import numba
import numpy as np

from robustlqr.layers import _kernel_lapack
from robustlqr.layers.robust_kkt import DEFINITENESS_TOLERANCE, GAP_TOLERANCE, RESIDUAL_TOLERANCE


@numba.njit(cache=True)
def unpack_symmetric(packed, n):
    """The symmetric n x n matrix whose upper triangle, row by row, is `packed`."""
    matrix = np.empty((n, n))
    index = 0
    for i in range(n):
        for j in range(i, n):
            matrix[i, j] = packed[index]
            matrix[j, i] = packed[index]
            index += 1
    return matrix


@numba.njit(cache=True)
def pack_upper(matrix, out):
    """The upper triangle of `matrix`, row by row, into `out`."""
    n = matrix.shape[0]
    index = 0
    for i in range(n):
        for j in range(i, n):
            out[index] = matrix[i, j]
            index += 1


@numba.njit(cache=True)
def unknowns(z, n, m):
    """(K, W, P, lambda) of packed z."""
    t = n * (n + 1) // 2
    K = z[: m * n].copy().reshape(m, n)
    W = unpack_symmetric(z[m * n : m * n + t], n)
    P = unpack_symmetric(z[m * n + t : m * n + 2 * t], n)
    return K, W, P, z[m * n + 2 * t]


@numba.njit(cache=True)
def stacked_gain(K, n):
    """L = [I; K]."""
    m = K.shape[0]
    L = np.zeros((n + m, n))
    for i in range(n):
        L[i, i] = 1.0
    L[n:, :] = K
    return L


@numba.njit(cache=True)
def admissible(z, mu, D, Q, R):
    """Whether z is where regime-1 Newton keeps its iterates: W > 0 and lambda D - Xi > 0."""
    n, m = Q.shape[0], R.shape[0]
    K, W, _, lam = unknowns(z, n, m)
    if not _kernel_lapack.positive_definite(W):
        return False
    L = stacked_gain(K, n)
    return _kernel_lapack.positive_definite(lam * D - L @ W @ L.T)


@numba.njit(cache=True)
def _derived(z, mu, D, Q, R):
    """What the residual and the Jacobian share (`robust_kkt.derive`, regime 1); ok False where
    lambda D - Xi is singular."""
    n, m = Q.shape[0], R.shape[0]
    K, W, P, lam = unknowns(z, n, m)
    L = stacked_gain(K, n)
    Xi = L @ W @ L.T
    Gamma, ok = _kernel_lapack.inverse(lam * D - Xi)
    V = -(mu @ Xi) @ Gamma
    Z12 = P @ V
    Z22 = V.T @ Z12
    S = Z22 - mu.T @ Z12 - Z12.T @ mu + mu.T @ P @ mu
    S[:n, :n] += Q - P
    S[n:, n:] += R
    return K, W, P, lam, L, Xi, Gamma, V, Z22, S, ok


@numba.njit(cache=True)
def _residual_of(W, P, lam, L, Xi, V, Z22, S, mu, D):
    n, m = W.shape[0], L.shape[0] - W.shape[0]
    t = n * (n + 1) // 2
    F = np.empty(m * n + 2 * t + 1)
    SL = S @ L
    F[: m * n] = SL[n:, :].copy().reshape(m * n)
    pack_upper(L.T @ SL, F[m * n : m * n + t])
    covariance = W - (mu - V) @ Xi @ mu.T
    for i in range(n):
        covariance[i, i] -= 1 + lam
    pack_upper(covariance, F[m * n + t : m * n + 2 * t])
    F[m * n + 2 * t] = np.trace(P) - np.sum(D * Z22)
    return F


@numba.njit(cache=True)
def residual(z, mu, D, Q, R):
    """F(z), as `robust_kkt.residual` in regime 1; NaN where lambda D - Xi is singular."""
    _, W, P, lam, L, Xi, _, V, Z22, S, ok = _derived(z, mu, D, Q, R)
    F = _residual_of(W, P, lam, L, Xi, V, Z22, S, mu, D)
    if not ok:
        F[:] = np.nan
    return F


# The Jacobian's blocks, as robust_kkt's helpers of the same names build them (row-major vec:
# vec(X dU Y^T) = kron(X, Y) vec(dU)), each added into a block of J at (row, column).


@numba.njit(cache=True)
def _add_kron(J, row, column, A, B, scale, rows=0, cols=0):
    """J[row:, column:] += scale kron(A, B); where rows > 0, with kron's columns taken as
    d/d vec(X^T) and turned into d/d vec(X), X (rows x cols) (`robust_kkt._of_transpose`)."""
    p, q = A.shape
    r, s = B.shape
    for i in range(p):
        for j in range(q):
            a = scale * A[i, j]
            if a != 0.0:
                for k in range(r):
                    for l in range(s):
                        c = j * s + l  # X^T[c // rows, c % rows] = X[c % rows, c // rows]
                        target = (c % rows) * cols + c // rows if rows > 0 else c
                        J[row + i * r + k, column + target] += a * B[k, l]


@numba.njit(cache=True)
def _kron_symmetric(X, Y):
    """d vec(X S Y^T) / d packed(S), S symmetric (`robust_kkt._kron_symmetric`)."""
    n = X.shape[1]
    r, s = X.shape[0], Y.shape[0]
    out = np.zeros((r * s, n * (n + 1) // 2))
    index = 0
    for i in range(n):
        for j in range(i, n):
            for a in range(r):
                for b in range(s):
                    value = X[a, i] * Y[b, j]
                    if i != j:
                        value += X[a, j] * Y[b, i]
                    out[a * s + b, index] = value
            index += 1
    return out


@numba.njit(cache=True)
def _add_rows(J, row, column, block, upper_of, symmetrise):
    """J[row:, column:] += block, its rows vec(Y) (Y n x n) taken as those of Y + Y^T where
    `symmetrise`, and only the rows of Y's upper triangle kept where `upper_of` > 0 (= n)."""
    if upper_of == 0:
        for a in range(block.shape[0]):
            for c in range(block.shape[1]):
                J[row + a, column + c] += block[a, c]
        return
    n = upper_of
    index = 0
    for i in range(n):
        for j in range(i, n):
            for c in range(block.shape[1]):
                value = block[i * n + j, c]
                if symmetrise:
                    value += block[j * n + i, c]
                J[row + index, column + c] += value
            index += 1


@numba.njit(cache=True)
def _packed_gradient(G, J, row, column):
    """J[row, column:] += d <G, S> / d packed(S), S symmetric."""
    n = G.shape[0]
    index = 0
    for i in range(n):
        for j in range(i, n):
            J[row, column + index] += G[i, j] + (G[j, i] if i != j else 0.0)
            index += 1


@numba.njit(cache=True)
def jacobian(z, mu, D, Q, R):
    """(F, dF/dz) in regime 1, as `robust_kkt.regular_jacobian` (its docstring derives the
    blocks); F is NaN where lambda D - Xi is singular."""
    n, m = Q.shape[0], R.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    N = mn + 2 * t + 1
    _, W, P, lam, L, Xi, Gamma, V, Z22, S, ok = _derived(z, mu, D, Q, R)
    F = _residual_of(W, P, lam, L, Xi, V, Z22, S, mu, D)
    J = np.zeros((N, N))
    if not ok:
        F[:] = np.nan
        return F, J
    mu_w = mu - V
    A = mu_w @ L
    B = np.ascontiguousarray(mu_w[:, n:])
    eye = np.eye(n)
    Gamma_L = Gamma @ L
    Gamma_2 = np.ascontiguousarray(Gamma[:, n:])
    H, h, g = L.T @ Gamma_L, L.T @ Gamma_2, np.ascontiguousarray(Gamma_2[n:, :])
    VD = V @ D
    dA_dlam, dB_dlam = VD @ Gamma_L, VD @ Gamma_2
    AW, PA, BtP = A @ W, P @ A, B.T @ P
    AtPA, AtPB = A.T @ PA, PA.T @ B
    S22 = np.ascontiguousarray(S[n:, n:])
    SL_2 = np.ascontiguousarray((S @ L)[n:, :])
    K_col, W_col, P_col, l_col = 0, mn, mn + t, mn + 2 * t
    P_row, W_row, l_row = mn, mn + t, mn + 2 * t

    # F_K rows
    _add_kron(J, 0, K_col, g, AtPA @ W, 1.0)
    _add_kron(J, 0, K_col, BtP @ B, H @ W, 1.0)
    _add_kron(J, 0, K_col, S22, eye, 1.0)
    _add_kron(J, 0, K_col, h.T @ W, AtPB, 1.0, m, n)
    _add_kron(J, 0, K_col, BtP @ AW, h, 1.0, m, n)
    _add_rows(J, 0, W_col, _kron_symmetric(np.ascontiguousarray(h.T), AtPA), 0, False)
    _add_rows(J, 0, W_col, _kron_symmetric(BtP @ A, H), 0, False)
    _add_rows(J, 0, P_col, _kron_symmetric(np.ascontiguousarray(B.T), np.ascontiguousarray(A.T)), 0, False)
    FK_l = dB_dlam.T @ PA + BtP @ dA_dlam
    for i in range(m):
        for j in range(n):
            J[i * n + j, l_col] += FK_l[i, j]

    # F_P rows (upper triangle of Y + Y^T)
    FP_K = np.zeros((n * n, mn))
    _add_kron(FP_K, 0, 0, h, AtPA @ W, 1.0)
    _add_kron(FP_K, 0, 0, H @ W, AtPB, 1.0, m, n)
    _add_kron(FP_K, 0, 0, eye, np.ascontiguousarray(SL_2.T), 1.0, m, n)
    _add_rows(J, P_row, K_col, FP_K, n, True)
    _add_rows(J, P_row, W_col, _kron_symmetric(H, AtPA), n, True)
    At = np.ascontiguousarray(A.T)
    _add_rows(J, P_row, P_col, _kron_symmetric(At, At) - _kron_symmetric(eye, eye), n, False)
    _add_rows(J, P_row, l_col, (dA_dlam.T @ PA).reshape(n * n, 1), n, True)

    # F_W rows
    FW_K = np.zeros((n * n, mn))
    _add_kron(FW_K, 0, 0, B, AW, -1.0)
    _add_rows(J, W_row, K_col, FW_K, n, True)
    _add_rows(J, W_row, W_col, _kron_symmetric(eye, eye) - _kron_symmetric(A, A), n, False)
    VDV = VD @ V.T
    _add_rows(J, W_row, l_col, (VDV - eye).reshape(n * n, 1), n, False)

    # the gap's row
    PVDG = P @ VD @ Gamma
    Fl_K = 2 * (B.T @ PVDG @ L @ W + np.ascontiguousarray(PVDG[:, n:]).T @ AW)
    for i in range(m):
        for j in range(n):
            J[l_row, K_col + i * n + j] += Fl_K[i, j]
    _packed_gradient(2 * A.T @ PVDG @ L, J, l_row, W_col)
    _packed_gradient(eye - VDV, J, l_row, P_col)
    J[l_row, l_col] += 2 * np.sum(PVDG * VD)
    return F, J


@numba.njit(cache=True)
def min_eigenvalue_relative(matrix, index):
    """The index-th smallest eigenvalue of matrix's symmetric part over its largest entry's
    magnitude (`robust_kkt.min_eigenvalue_relative`)."""
    symmetric = (matrix + matrix.T) / 2
    scale = max(np.max(np.abs(symmetric)), np.finfo(np.float64).tiny)
    return _kernel_lapack.symmetric_eigenvalues(symmetric)[index] / scale


@numba.njit(cache=True)
def lmi_matrix(mu, D, Xi, lam):
    """The program's M, PSD at a feasible point (`robust_kkt.lmi_matrix`)."""
    n, k = mu.shape
    M = np.empty((n + k, n + k))
    mu_Xi = mu @ Xi
    M[:n, :n] = Xi[:n, :n] - mu_Xi @ mu.T
    for i in range(n):
        M[i, i] -= lam + 1
    M[:n, n:] = mu_Xi
    M[n:, :n] = mu_Xi.T
    M[n:, n:] = lam * D - Xi
    return M


@numba.njit(cache=True)
def certified_point(z, F, W, dual, Xi, lam, set_block_ok, S, mu, D, Q, R):
    """The certificate's checks shared by both regimes (`robust_kkt.certify`), given the residual
    F at z, the dual block (P, or [[P, p], [p^T, tau]]) and whether lambda D - Xi passed its
    regime's test."""
    n = Q.shape[0]
    tol = DEFINITENESS_TOLERANCE
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(F))):
        return False
    primal_cost = np.sum(Q * Xi[:n, :n]) + np.sum(R * Xi[n:, n:])
    dual_cost = np.trace(dual[:n, :n])
    return (
        np.max(np.abs(F)) <= RESIDUAL_TOLERANCE * (1 + np.max(np.abs(z)))
        and set_block_ok
        and min_eigenvalue_relative(W, 0) > tol
        and min_eigenvalue_relative(dual, 0) >= -tol
        and min_eigenvalue_relative(np.ascontiguousarray(S[n:, n:]), 0) > tol
        and min_eigenvalue_relative(lmi_matrix(mu, D, Xi, lam), 0) >= -tol
        and abs(primal_cost - dual_cost) <= GAP_TOLERANCE * abs(dual_cost)
    )


@numba.njit(cache=True)
def certify(z, mu, D, Q, R):
    """True where z is certified the global optimum in regime 1 (`robust_kkt.certify`)."""
    if not np.all(np.isfinite(z)):
        return False
    _, W, P, lam, L, Xi, _, V, Z22, S, ok = _derived(z, mu, D, Q, R)
    if not ok:
        return False
    F = _residual_of(W, P, lam, L, Xi, V, Z22, S, mu, D)
    set_block_ok = min_eigenvalue_relative(lam * D - Xi, 0) > DEFINITENESS_TOLERANCE
    return certified_point(z, F, W, P, Xi, lam, set_block_ok, S, mu, D, Q, R)
