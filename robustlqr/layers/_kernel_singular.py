"""The regime-2 (SINGULAR) residual of the robust program and its Jacobian, compiled, for one
problem: the same functions as `robust_kkt.residual` and `robust_kkt.singular_jacobian` (which
derive them and are the reference: a test holds the two equal), on numpy arrays, without torch's
cost per operation. The packing of the unknowns z and the order of the residual's rows are
`robust_kkt`'s.

Every function takes z (N,), mu (n, n+m), D (n+m, n+m), Q (n, n), R (m, m), float64, C order.
Where torch inverts without raising (`torch.linalg.inv_ex`), `_kernel_lapack.inverse` reports a
singular matrix instead, and F comes back NaN: the caller takes a non-finite residual as inadmissible.

The products and sums are loops over C-ordered arrays rather than numpy expressions: numba
compiles each expression (a - b, A.T @ B) on its own, which made the first compilation take twice
as long, and for matrices this small the loops are no slower than numba's calls into BLAS
(faster at n = m = 3).
"""

import numba
import numpy as np

from robustlqr.layers import _kernel_lapack, _kernel_regular
from robustlqr.layers.robust_kkt import DEFINITENESS_TOLERANCE


@numba.njit(cache=True)
def _mm(A, B):
    """A B."""
    out = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for q in range(A.shape[1]):
            a = A[i, q]
            for j in range(B.shape[1]):
                out[i, j] += a * B[q, j]
    return out


@numba.njit(cache=True)
def _tm(A, B):
    """A^T B."""
    out = np.zeros((A.shape[1], B.shape[1]))
    for q in range(A.shape[0]):
        for i in range(A.shape[1]):
            a = A[q, i]
            for j in range(B.shape[1]):
                out[i, j] += a * B[q, j]
    return out


@numba.njit(cache=True)
def _mt(A, B):
    """A B^T."""
    out = np.empty((A.shape[0], B.shape[0]))
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            total = 0.0
            for q in range(A.shape[1]):
                total += A[i, q] * B[j, q]
            out[i, j] = total
    return out


@numba.njit(cache=True)
def _mv(A, x):
    """A x."""
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        for q in range(A.shape[1]):
            out[i] += A[i, q] * x[q]
    return out


@numba.njit(cache=True)
def _tv(A, x):
    """A^T x."""
    out = np.zeros(A.shape[1])
    for q in range(A.shape[0]):
        for i in range(A.shape[1]):
            out[i] += A[q, i] * x[q]
    return out


@numba.njit(cache=True)
def _dot(a, b):
    """a . b for vectors."""
    total = 0.0
    for i in range(a.shape[0]):
        total += a[i] * b[i]
    return total


@numba.njit(cache=True)
def _inner(A, B):
    """<A, B> = trace(A^T B)."""
    total = 0.0
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            total += A[i, j] * B[i, j]
    return total


@numba.njit(cache=True)
def _add_to(out, term, scale):
    """out += scale term, in place (matrices)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] += scale * term[i, j]


@numba.njit(cache=True)
def _sum(A, B, scale):
    """A + scale B (matrices)."""
    total = A.copy()
    _add_to(total, B, scale)
    return total


@numba.njit(cache=True)
def _scaled(A, scale):
    """scale A (matrices)."""
    return _sum(np.zeros_like(A), A, scale)


@numba.njit(cache=True)
def _combine(a, alpha, b, beta):
    """alpha a + beta b (vectors)."""
    total = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        total[i] = alpha * a[i] + beta * b[i]
    return total


@numba.njit(cache=True)
def _add_outer_to(out, a, b, scale):
    """out += scale a b^T, in place."""
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i, j] += scale * a[i] * b[j]


@numba.njit(cache=True)
def _outer(a, b):
    """a b^T."""
    out = np.zeros((a.shape[0], b.shape[0]))
    _add_outer_to(out, a, b, 1.0)
    return out


@numba.njit(cache=True)
def _rows_from(matrix, start):
    """matrix[start:, :], C order."""
    out = np.empty((matrix.shape[0] - start, matrix.shape[1]))
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = matrix[start + i, j]
    return out


@numba.njit(cache=True)
def _columns_from(matrix, start):
    """matrix[:, start:], C order."""
    out = np.empty((matrix.shape[0], matrix.shape[1] - start))
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = matrix[i, start + j]
    return out


@numba.njit(cache=True)
def _transpose(matrix):
    """matrix^T, C order."""
    out = np.empty((matrix.shape[1], matrix.shape[0]))
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            out[j, i] = matrix[i, j]
    return out


@numba.njit(cache=True)
def _as_column(vector):
    """The vector as a (size x 1) matrix, a factor of a Kronecker product."""
    out = np.empty((vector.shape[0], 1))
    for i in range(vector.shape[0]):
        out[i, 0] = vector[i]
    return out


@numba.njit(cache=True)
def _derive(z, mu, D, Q, R):
    """The unknowns of z and what `robust_kkt.derive` makes of them in regime 2:
    (W, P, lam, x, p, tau, L, Xi, D^-1, w, v, Gamma, V, Z22, S, ok); ok is False where D or
    lambda D - Xi + w w^T is singular (the rest is then garbage, but no error)."""
    n, m = Q.shape[0], R.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    W = _kernel_regular.unpack_symmetric(z[mn:], n)
    P = _kernel_regular.unpack_symmetric(z[mn + t :], n)
    lam = z[mn + 2 * t]
    start = mn + 2 * t + 1
    x, p, tau = z[start : start + n].copy(), z[start + n : start + 2 * n].copy(), z[start + 2 * n]
    L = np.zeros((n + m, n))
    for i in range(n):
        L[i, i] = 1.0
    for i in range(m):
        for j in range(n):
            L[n + i, j] = z[i * n + j]
    Xi = _mt(_mm(L, W), L)
    D_inverse, D_ok = _kernel_lapack.inverse(D)
    w = _mv(L, x)
    v = _mv(D_inverse, w)
    shifted = _sum(_scaled(D, lam), Xi, -1.0)
    _add_outer_to(shifted, w, w, 1.0)
    Gamma, Gamma_ok = _kernel_lapack.inverse(shifted)
    V = _scaled(_mm(_mm(mu, Xi), Gamma), -1.0)
    Z12 = _mm(P, V)
    _add_outer_to(Z12, p, v, 1.0)
    Z22 = _tm(V, Z12)
    _add_outer_to(Z22, v, _tv(V, p), 1.0)
    _add_outer_to(Z22, v, v, tau)
    S = _sum(Z22, _tm(mu, Z12), -1.0)
    _add_to(S, _tm(Z12, mu), -1.0)
    _add_to(S, _tm(mu, _mm(P, mu)), 1.0)
    for i in range(n):
        for j in range(n):
            S[i, j] += Q[i, j] - P[i, j]
    for i in range(m):
        for j in range(m):
            S[n + i, n + j] += R[i, j]
    return W, P, lam, x, p, tau, L, Xi, D_inverse, w, v, Gamma, V, Z22, S, D_ok and Gamma_ok


@numba.njit(cache=True)
def _residual_of(W, P, lam, x, L, Xi, v, V, Z22, S, mu, D):
    """`robust_kkt._residual_of` in regime 2, from what `_derive` made of z."""
    n, m = W.shape[0], L.shape[0] - W.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    gap = mn + 2 * t
    F = np.empty(gap + 2 + 2 * n)
    SL = _mm(S, L)
    for i in range(m):
        for j in range(n):
            F[i * n + j] = SL[n + i, j]
    _kernel_regular.pack_upper(_tm(L, SL), F[mn:])
    covariance = _sum(W, _mm(_sum(mu, V, -1.0), _mt(Xi, mu)), -1.0)
    for i in range(n):
        covariance[i, i] -= 1 + lam
    _kernel_regular.pack_upper(covariance, F[mn + t :])
    F[gap] = np.trace(P) - _inner(_transpose(D), Z22)
    ell = _tv(L, v)  # E x, E = L^T D^-1 L
    kernel = _mv(mu, _mv(L, x))
    eigen = _combine(_mv(W, ell), 1.0, x, -lam)
    for i in range(n):
        F[gap + 1 + i] = kernel[i]
        F[gap + 1 + n + i] = eigen[i]
    F[gap + 1 + 2 * n] = _dot(x, ell) - 1
    return F


@numba.njit(cache=True)
def singular_residual(z, mu, D, Q, R):
    """F(z), as `robust_kkt.residual` in regime 2; all NaN where D or lambda D - Xi + w w^T is
    singular."""
    W, P, lam, x, _, _, L, Xi, _, _, v, _, V, Z22, S, ok = _derive(z, mu, D, Q, R)
    F = _residual_of(W, P, lam, x, L, Xi, v, V, Z22, S, mu, D)
    if not ok:
        F.fill(np.nan)
    return F


# The Jacobian's blocks are Kronecker products (row-major vec: vec(X dU Y^T) = kron(X, Y) vec(dU)),
# added into J through maps of their rows and columns: one loop gives robust_kkt's _kron,
# _of_transpose, _kron_symmetric, _transpose_rows and the packed rows, by the maps below.


@numba.njit(cache=True)
def _span(start, count):
    """The map start, start + 1, ...: a block placed as it is."""
    entries = np.empty(count, np.int64)
    for i in range(count):
        entries[i] = start + i
    return entries


@numba.njit(cache=True)
def _transposed(start, r, s):
    """Entry i s + a of vec(Y) (Y r x s) to entry a r + i of vec(Y^T): as rows,
    `robust_kkt._transpose_rows`; as the columns of vec(dK^T) (r, s = n, m), `_of_transpose`."""
    entries = np.empty(r * s, np.int64)
    for i in range(r):
        for a in range(s):
            entries[i * s + a] = start + a * r + i
    return entries


@numba.njit(cache=True)
def _upper(start, n):
    """Entry i n + j of vec(Y) (n x n) to its place in the packed upper triangle, -1 (dropped)
    below the diagonal: the rows `pack_symmetric` keeps."""
    entries = np.full(n * n, -1, np.int64)
    index = start
    for i in range(n):
        for j in range(i, n):
            entries[i * n + j] = index
            index += 1
    return entries


@numba.njit(cache=True)
def _symmetric(start, n):
    """Entry i n + j of vec(S) (n x n, symmetric) to the packed entry of S_ij = S_ji: as columns,
    kron(X, Y) summed onto them is `robust_kkt._kron_symmetric(X, Y)`."""
    entries = _upper(start, n)
    for i in range(n):
        for j in range(i):
            entries[i * n + j] = entries[j * n + i]
    return entries


@numba.njit(cache=True)
def _add_kron(out, rows, columns, X, Y, scale):
    """out[rows[i r + a], columns[j s + b]] += scale X[i, j] Y[a, b] (Y r x s): kron(X, Y) placed
    by the maps; a row mapped to -1 is dropped, columns mapped to the same one add up."""
    p, q = X.shape
    r, s = Y.shape
    for i in range(p):
        for a in range(r):
            row = rows[i * r + a]
            if row < 0:
                continue
            for j in range(q):
                factor = scale * X[i, j]
                if factor != 0.0:
                    for b in range(s):
                        out[row, columns[j * s + b]] += factor * Y[a, b]


@numba.njit(cache=True)
def _add_block(out, rows, columns, block, scale):
    """out[rows[i], columns[c]] += scale block[i, c]."""
    for i in range(block.shape[0]):
        for c in range(block.shape[1]):
            out[rows[i], columns[c]] += scale * block[i, c]


@numba.njit(cache=True)
def _add_column(out, rows, column, matrix, scale):
    """out[rows, column] += scale vec(matrix)."""
    s = matrix.shape[1]
    for i in range(matrix.shape[0]):
        for a in range(s):
            if rows[i * s + a] >= 0:
                out[rows[i * s + a], column] += scale * matrix[i, a]


@numba.njit(cache=True)
def _add_packed_gradient(out, row, start, G, scale):
    """out[row, start:] += scale d <G, S> / d packed(S), S symmetric (`robust_kkt._packed_gradient`)."""
    n = G.shape[0]
    index = start
    for i in range(n):
        for j in range(i, n):
            out[row, index] += scale * (G[i, j] + (G[j, i] if i != j else 0.0))
            index += 1


@numba.njit(cache=True)
def _add_of_mu_w(out, rows, scale, Lf, Rt, model, columns):
    """out[rows] += scale d vec(Lf mu_w Rt) / dz on the columns of K, W, lambda and x (the nested
    `of_mu_w` of `robust_kkt.singular_jacobian`). `model` holds what it reads of the point,
    `columns` the maps of those unknowns' columns."""
    Gamma, L, W, A, B, V2, VL, VD, AW_Vwx, gamma, Vw, x = model
    K_columns, K_transposed_columns, W_columns, lam_column, x_columns = columns
    n = L.shape[1]
    GRt = _mm(Gamma, Rt)
    GRtT_L = _tm(GRt, L)
    Rt_gamma = _tv(Rt, gamma)
    _add_kron(out, rows, K_columns, _mm(Lf, B), _mm(GRtT_L, W), scale)
    _add_kron(out, rows, K_columns, _mm(Lf, V2), _outer(Rt_gamma, x), scale)
    _add_kron(out, rows, K_transposed_columns, _mm(Lf, AW_Vwx), _transpose(_rows_from(GRt, n)), scale)
    _add_kron(out, rows, W_columns, _mm(Lf, A), GRtT_L, scale)
    _add_column(out, rows, lam_column, _mm(_mm(Lf, VD), GRt), scale)
    _add_kron(out, rows, x_columns, _mm(Lf, VL), _as_column(Rt_gamma), scale)
    _add_kron(out, rows, x_columns, _as_column(_mv(Lf, Vw)), GRtT_L, scale)


@numba.njit(cache=True)
def singular_jacobian(z, mu, D, Q, R):
    """(F, dF/dz) in regime 2, as `robust_kkt.singular_jacobian` (its docstring derives the
    blocks, the comments below name them as it does); F and J are NaN where D or
    lambda D - Xi + w w^T is singular."""
    n, m = Q.shape[0], R.shape[0]
    k, mn, t = n + m, m * n, n * (n + 1) // 2
    N = mn + 2 * t + 2 + 2 * n
    W, P, lam, x, p, tau, L, Xi, D_inverse, w, v, Gamma, V, Z22, S, ok = _derive(z, mu, D, Q, R)
    F = _residual_of(W, P, lam, x, L, Xi, v, V, Z22, S, mu, D)
    J = np.zeros((N, N))
    if not ok:
        F.fill(np.nan)
        J.fill(np.nan)
        return F, J
    P_row, W_row, gap_row = mn, mn + t, mn + 2 * t
    kernel_row, eigen_row, norm_row = gap_row + 1, gap_row + 1 + n, gap_row + 1 + 2 * n
    lam_column, x_column, p_column, tau_column = mn + 2 * t, mn + 2 * t + 1, mn + 2 * t + 1 + n, N - 1
    K_rows, K_transposed_rows = _span(0, mn), _transposed(0, n, m)
    P_upper_rows, W_upper_rows, eigen_rows = _upper(P_row, n), _upper(W_row, n), _span(eigen_row, n)
    K_columns, K_transposed_columns = _span(0, mn), _transposed(0, n, m)
    W_columns, P_columns = _symmetric(mn, n), _symmetric(mn + t, n)
    x_columns, p_columns = _span(x_column, n), _span(p_column, n)
    columns = (K_columns, K_transposed_columns, W_columns, lam_column, x_columns)

    eye = np.eye(n)
    mu_w = _sum(mu, V, -1.0)
    A = _mm(mu_w, L)
    B = _columns_from(mu_w, n)
    At, Bt = _transpose(A), _transpose(B)
    V2 = _columns_from(V, n)
    v2 = v[n:].copy()
    ell = _tv(L, v)
    gamma = _mv(Gamma, w)
    Vw = _mv(V, w)
    VD = _mm(V, D)
    AW = _mm(A, W)
    AW_Vwx = AW.copy()
    _add_outer_to(AW_Vwx, Vw, x, 1.0)
    model = (Gamma, L, W, A, B, V2, _mm(V, L), VD, AW_Vwx, gamma, Vw, x)

    # w = L x depends on K and x only: dw, dv = D^-1 dw and dl' = L^T dv are kept on those
    # columns, which w_columns place in J.
    w_columns = np.concatenate((K_columns, x_columns))
    Jw = np.zeros((k, mn + n))
    for i in range(m):
        for j in range(n):
            Jw[n + i, i * n + j] = x[j]
    for i in range(k):
        for j in range(n):
            Jw[i, mn + j] = L[i, j]
    Jv = _mm(D_inverse, Jw)
    Jl = _tm(L, Jv)
    G1 = _mm(P, A)
    _add_outer_to(G1, p, ell, -1.0)
    G1t = _transpose(G1)
    G2 = _mm(Bt, P)
    _add_outer_to(G2, v2, p, -1.0)
    g = _as_column(_combine(ell, tau, _tv(A, p), -1.0))
    h2 = _as_column(_combine(v2, tau, _tv(B, p), -1.0))

    # F_K = (S L)[n:]
    _add_of_mu_w(J, K_rows, 1.0, G2, L, model, columns)
    _add_of_mu_w(J, K_transposed_rows, 1.0, G1t, _columns_from(np.eye(k), n), model, columns)
    _add_kron(J, K_rows, K_columns, _columns_from(_rows_from(S, n), n), eye, 1.0)
    _add_kron(J, K_rows, P_columns, Bt, At, 1.0)
    _add_kron(J, K_rows, p_columns, Bt, _as_column(ell), -1.0)
    _add_kron(J, K_rows, p_columns, _as_column(v2), At, -1.0)
    _add_column(J, K_rows, tau_column, _outer(v2, ell), 1.0)
    _add_kron(J, K_rows, w_columns, h2, Jl, 1.0)
    _add_kron(J, K_rows, w_columns, _rows_from(Jv, n), g, 1.0)

    # F_P = L^T S L = sym(T) - dP + A^T dP A + dtau l l^T; T collected on all n x n rows first
    T = np.zeros((n * n, N))
    T_rows = _span(0, n * n)
    _add_of_mu_w(T, _transposed(0, n, n), 1.0, G1t, L, model, columns)
    _add_kron(T, T_rows, K_transposed_columns, eye, _transpose(_rows_from(_mm(S, L), n)), 1.0)
    _add_kron(T, T_rows, p_columns, At, _as_column(ell), -1.0)
    _add_kron(T, T_rows, w_columns, Jl, g, 1.0)
    index = P_row
    for i in range(n):
        for j in range(i, n):
            for c in range(N):
                J[index, c] += T[i * n + j, c] + T[j * n + i, c]
            index += 1
    _add_kron(J, P_upper_rows, P_columns, At, At, 1.0)
    _add_kron(J, P_upper_rows, P_columns, eye, eye, -1.0)
    _add_column(J, P_upper_rows, tau_column, _outer(ell, ell), 1.0)

    # F_W = W - (1 + lambda) I - mu_w Xi mu^T
    _add_of_mu_w(J, W_upper_rows, -1.0, eye, _mt(Xi, mu), model, columns)
    Ab = _mm(mu, L)
    _add_kron(J, W_upper_rows, K_columns, B, _mm(Ab, W), -1.0)
    _add_kron(J, W_upper_rows, K_transposed_columns, AW, _columns_from(mu, n), -1.0)
    _add_kron(J, W_upper_rows, W_columns, A, Ab, -1.0)
    _add_kron(J, W_upper_rows, W_columns, eye, eye, 1.0)
    _add_column(J, W_upper_rows, lam_column, eye, -1.0)

    # the gap's row
    N0 = _mm(P, VD)
    _add_outer_to(N0, p, w, 1.0)
    N0G = _mm(N0, Gamma)
    N0_gamma = _mv(N0, gamma)
    gap_K = _mm(_mm(_mm(Bt, N0G), L), W)
    _add_to(gap_K, _tm(_columns_from(N0G, n), AW_Vwx), 1.0)
    _add_outer_to(gap_K, _tv(V2, N0_gamma), x, 1.0)
    for i in range(m):
        for j in range(n):
            J[gap_row, i * n + j] += 2 * gap_K[i, j]
    _add_packed_gradient(J, gap_row, mn, _mm(_mm(At, N0G), L), 2.0)
    _add_packed_gradient(J, gap_row, mn + t, _sum(eye, _mt(VD, V), -1.0), 1.0)
    J[gap_row, lam_column] += 2 * _inner(N0G, VD)
    gap_x = _combine(_tv(_mm(V, L), N0_gamma), 2.0, _tv(_mm(N0G, L), Vw), 2.0)
    for i in range(n):
        J[gap_row, x_column + i] += gap_x[i]
        J[gap_row, p_column + i] -= 2 * Vw[i]
    J[gap_row, tau_column] -= _dot(w, v)
    c_w = _combine(_tv(V, p), 2.0, v, 2 * tau)
    _add_block(J, np.array([gap_row]), w_columns, _tm(_as_column(c_w), Jw), -1.0)

    # F_x1 = mu w; F_x2 = W l - lambda x; F_n = w . v - 1
    _add_block(J, _span(kernel_row, n), w_columns, _mm(mu, Jw), 1.0)
    _add_kron(J, eigen_rows, K_transposed_columns, W, _transpose(_as_column(v2)), 1.0)
    _add_kron(J, eigen_rows, W_columns, eye, _transpose(_as_column(ell)), 1.0)
    for i in range(n):
        J[eigen_row + i, lam_column] -= x[i]
        J[eigen_row + i, x_column + i] -= lam
    _add_block(J, eigen_rows, w_columns, _mm(W, Jl), 1.0)
    _add_block(J, np.array([norm_row]), w_columns, _tm(_as_column(v), Jw), 2.0)
    return F, J


@numba.njit(cache=True)
def certify(z, mu, D, Q, R):
    """True where z is certified the global optimum in regime 2 (`robust_kkt.certify`): besides
    the checks of both regimes, lambda D - Xi has one zero eigenvalue and no negative one, and
    the dual block is C = [[P, p], [p^T, tau]]."""
    if not np.all(np.isfinite(z)):
        return False
    W, P, lam, x, p, tau, L, Xi, _, _, v, _, V, Z22, S, ok = _derive(z, mu, D, Q, R)
    if not ok:
        return False
    F = _residual_of(W, P, lam, x, L, Xi, v, V, Z22, S, mu, D)
    n = W.shape[0]
    dual = np.empty((n + 1, n + 1))
    dual[:n, :n] = P
    dual[:n, n] = p
    dual[n, :n] = p
    dual[n, n] = tau
    set_block = lam * D - Xi
    set_block_ok = (
        _kernel_regular.min_eigenvalue_relative(set_block, 0) >= -DEFINITENESS_TOLERANCE
        and _kernel_regular.min_eigenvalue_relative(set_block, 1) > DEFINITENESS_TOLERANCE
    )
    return _kernel_regular.certified_point(z, F, W, dual, Xi, lam, set_block_ok, S, mu, D, Q, R)
