"""The regime-2 (SINGULAR) residual of the robust program and its Jacobian, compiled, for one
problem: the same functions as `robust_kkt.residual` and `robust_kkt.singular_jacobian` (which
derive them and are the reference: a test holds the two equal), on numpy arrays, without torch's
cost per operation. The packing of the unknowns z and the order of the residual's rows are
`robust_kkt`'s.

Every function takes z (N,), mu (n, n+m), D (n+m, n+m), Q (n, n), R (m, m), float64, C order.
Where torch inverts without raising (`torch.linalg.inv_ex`), `_kernel_algebra.symmetric_inverse`
reports a singular matrix instead, and F comes back NaN: the caller takes a non-finite residual as
inadmissible.

The algebra is `_kernel_algebra`'s loops (why: there).
"""

import numpy as np

from robustlqr.layers import _kernel_regular
from robustlqr.layers._kernel_algebra import (
    ab,
    abt,
    add_outer_to,
    add_to,
    atb,
    atx,
    ax,
    block_from,
    combination,
    dot,
    inner,
    outer,
    plus,
    scaled,
    symmetric_inverse,
    transpose,
)
from robustlqr.layers._kernel_cache import kernel
from robustlqr.layers.robust_kkt import DEFINITENESS_TOLERANCE


@kernel
def _as_column(vector):
    """The vector as a (size x 1) matrix, a factor of a Kronecker product."""
    out = np.empty((vector.shape[0], 1))
    for i in range(vector.shape[0]):
        out[i, 0] = vector[i]
    return out


@kernel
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
    Xi = abt(ab(L, W), L)
    D_inverse, D_ok = symmetric_inverse(D)
    w = ax(L, x)
    v = ax(D_inverse, w)
    shifted = plus(scaled(D, lam), Xi, -1.0)
    add_outer_to(shifted, w, w, 1.0)
    Gamma, Gamma_ok = symmetric_inverse(shifted)
    V = scaled(ab(ab(mu, Xi), Gamma), -1.0)
    Z12 = ab(P, V)
    add_outer_to(Z12, p, v, 1.0)
    Z22 = atb(V, Z12)
    add_outer_to(Z22, v, atx(V, p), 1.0)
    add_outer_to(Z22, v, v, tau)
    S = plus(Z22, atb(mu, Z12), -1.0)
    add_to(S, atb(Z12, mu), -1.0)
    add_to(S, atb(mu, ab(P, mu)), 1.0)
    for i in range(n):
        for j in range(n):
            S[i, j] += Q[i, j] - P[i, j]
    for i in range(m):
        for j in range(m):
            S[n + i, n + j] += R[i, j]
    return W, P, lam, x, p, tau, L, Xi, D_inverse, w, v, Gamma, V, Z22, S, D_ok and Gamma_ok


@kernel
def _residual_of(W, P, lam, x, L, Xi, v, V, Z22, S, mu, D):
    """`robust_kkt._residual_of` in regime 2, from what `_derive` made of z."""
    n, m = W.shape[0], L.shape[0] - W.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    gap = mn + 2 * t
    F = np.empty(gap + 2 + 2 * n)
    SL = ab(S, L)
    for i in range(m):
        for j in range(n):
            F[i * n + j] = SL[n + i, j]
    _kernel_regular.pack_upper(atb(L, SL), F[mn:])
    covariance = plus(W, ab(plus(mu, V, -1.0), abt(Xi, mu)), -1.0)
    for i in range(n):
        covariance[i, i] -= 1 + lam
    _kernel_regular.pack_upper(covariance, F[mn + t :])
    F[gap] = np.trace(P) - inner(transpose(D), Z22)
    ell = atx(L, v)  # E x, E = L^T D^-1 L
    kernel = ax(mu, ax(L, x))
    eigen = combination(ax(W, ell), 1.0, x, -lam)
    for i in range(n):
        F[gap + 1 + i] = kernel[i]
        F[gap + 1 + n + i] = eigen[i]
    F[gap + 1 + 2 * n] = dot(x, ell) - 1
    return F


@kernel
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


@kernel
def _span(start, count):
    """The map start, start + 1, ...: a block placed as it is."""
    entries = np.empty(count, np.int64)
    for i in range(count):
        entries[i] = start + i
    return entries


@kernel
def _transposed(start, r, s):
    """Entry i s + a of vec(Y) (Y r x s) to entry a r + i of vec(Y^T): as rows,
    `robust_kkt._transpose_rows`; as the columns of vec(dK^T) (r, s = n, m), `_of_transpose`."""
    entries = np.empty(r * s, np.int64)
    for i in range(r):
        for a in range(s):
            entries[i * s + a] = start + a * r + i
    return entries


@kernel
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


@kernel
def _symmetric(start, n):
    """Entry i n + j of vec(S) (n x n, symmetric) to the packed entry of S_ij = S_ji: as columns,
    kron(X, Y) summed onto them is `robust_kkt._kron_symmetric(X, Y)`."""
    entries = _upper(start, n)
    for i in range(n):
        for j in range(i):
            entries[i * n + j] = entries[j * n + i]
    return entries


@kernel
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


@kernel
def _add_block(out, rows, columns, block, scale):
    """out[rows[i], columns[c]] += scale block[i, c]."""
    for i in range(block.shape[0]):
        for c in range(block.shape[1]):
            out[rows[i], columns[c]] += scale * block[i, c]


@kernel
def _add_column(out, rows, column, matrix, scale):
    """out[rows, column] += scale vec(matrix)."""
    s = matrix.shape[1]
    for i in range(matrix.shape[0]):
        for a in range(s):
            if rows[i * s + a] >= 0:
                out[rows[i * s + a], column] += scale * matrix[i, a]


@kernel
def _add_packed_gradient(out, row, start, G, scale):
    """out[row, start:] += scale d <G, S> / d packed(S), S symmetric (`robust_kkt._packed_gradient`)."""
    n = G.shape[0]
    index = start
    for i in range(n):
        for j in range(i, n):
            out[row, index] += scale * (G[i, j] + (G[j, i] if i != j else 0.0))
            index += 1


@kernel
def _add_of_mu_w(out, rows, scale, Lf, Rt, model, columns):
    """out[rows] += scale d vec(Lf mu_w Rt) / dz on the columns of K, W, lambda and x (the nested
    `of_mu_w` of `robust_kkt.singular_jacobian`). `model` holds what it reads of the point,
    `columns` the maps of those unknowns' columns."""
    Gamma, L, W, A, B, V2, VL, VD, AW_Vwx, gamma, Vw, x = model
    K_columns, K_transposed_columns, W_columns, lam_column, x_columns = columns
    n = L.shape[1]
    GRt = ab(Gamma, Rt)
    GRtT_L = atb(GRt, L)
    Rt_gamma = atx(Rt, gamma)
    _add_kron(out, rows, K_columns, ab(Lf, B), ab(GRtT_L, W), scale)
    _add_kron(out, rows, K_columns, ab(Lf, V2), outer(Rt_gamma, x), scale)
    _add_kron(out, rows, K_transposed_columns, ab(Lf, AW_Vwx), transpose(block_from(GRt, n, 0)), scale)
    _add_kron(out, rows, W_columns, ab(Lf, A), GRtT_L, scale)
    _add_column(out, rows, lam_column, ab(ab(Lf, VD), GRt), scale)
    _add_kron(out, rows, x_columns, ab(Lf, VL), _as_column(Rt_gamma), scale)
    _add_kron(out, rows, x_columns, _as_column(ax(Lf, Vw)), GRtT_L, scale)


@kernel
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
    mu_w = plus(mu, V, -1.0)
    A = ab(mu_w, L)
    B = block_from(mu_w, 0, n)
    At, Bt = transpose(A), transpose(B)
    V2 = block_from(V, 0, n)
    v2 = v[n:].copy()
    ell = atx(L, v)
    gamma = ax(Gamma, w)
    Vw = ax(V, w)
    VD = ab(V, D)
    AW = ab(A, W)
    AW_Vwx = AW.copy()
    add_outer_to(AW_Vwx, Vw, x, 1.0)
    model = (Gamma, L, W, A, B, V2, ab(V, L), VD, AW_Vwx, gamma, Vw, x)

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
    Jv = ab(D_inverse, Jw)
    Jl = atb(L, Jv)
    G1 = ab(P, A)
    add_outer_to(G1, p, ell, -1.0)
    G1t = transpose(G1)
    G2 = ab(Bt, P)
    add_outer_to(G2, v2, p, -1.0)
    g = _as_column(combination(ell, tau, atx(A, p), -1.0))
    h2 = _as_column(combination(v2, tau, atx(B, p), -1.0))

    # F_K = (S L)[n:]
    _add_of_mu_w(J, K_rows, 1.0, G2, L, model, columns)
    _add_of_mu_w(J, K_transposed_rows, 1.0, G1t, block_from(np.eye(k), 0, n), model, columns)
    _add_kron(J, K_rows, K_columns, block_from(block_from(S, n, 0), 0, n), eye, 1.0)
    _add_kron(J, K_rows, P_columns, Bt, At, 1.0)
    _add_kron(J, K_rows, p_columns, Bt, _as_column(ell), -1.0)
    _add_kron(J, K_rows, p_columns, _as_column(v2), At, -1.0)
    _add_column(J, K_rows, tau_column, outer(v2, ell), 1.0)
    _add_kron(J, K_rows, w_columns, h2, Jl, 1.0)
    _add_kron(J, K_rows, w_columns, block_from(Jv, n, 0), g, 1.0)

    # F_P = L^T S L = sym(T) - dP + A^T dP A + dtau l l^T; T collected on all n x n rows first
    T = np.zeros((n * n, N))
    T_rows = _span(0, n * n)
    _add_of_mu_w(T, _transposed(0, n, n), 1.0, G1t, L, model, columns)
    _add_kron(T, T_rows, K_transposed_columns, eye, transpose(block_from(ab(S, L), n, 0)), 1.0)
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
    _add_column(J, P_upper_rows, tau_column, outer(ell, ell), 1.0)

    # F_W = W - (1 + lambda) I - mu_w Xi mu^T
    _add_of_mu_w(J, W_upper_rows, -1.0, eye, abt(Xi, mu), model, columns)
    Ab = ab(mu, L)
    _add_kron(J, W_upper_rows, K_columns, B, ab(Ab, W), -1.0)
    _add_kron(J, W_upper_rows, K_transposed_columns, AW, block_from(mu, 0, n), -1.0)
    _add_kron(J, W_upper_rows, W_columns, A, Ab, -1.0)
    _add_kron(J, W_upper_rows, W_columns, eye, eye, 1.0)
    _add_column(J, W_upper_rows, lam_column, eye, -1.0)

    # the gap's row
    N0 = ab(P, VD)
    add_outer_to(N0, p, w, 1.0)
    N0G = ab(N0, Gamma)
    N0_gamma = ax(N0, gamma)
    gap_K = ab(ab(ab(Bt, N0G), L), W)
    add_to(gap_K, atb(block_from(N0G, 0, n), AW_Vwx), 1.0)
    add_outer_to(gap_K, atx(V2, N0_gamma), x, 1.0)
    for i in range(m):
        for j in range(n):
            J[gap_row, i * n + j] += 2 * gap_K[i, j]
    _add_packed_gradient(J, gap_row, mn, ab(ab(At, N0G), L), 2.0)
    _add_packed_gradient(J, gap_row, mn + t, plus(eye, abt(VD, V), -1.0), 1.0)
    J[gap_row, lam_column] += 2 * inner(N0G, VD)
    gap_x = combination(atx(ab(V, L), N0_gamma), 2.0, atx(ab(N0G, L), Vw), 2.0)
    for i in range(n):
        J[gap_row, x_column + i] += gap_x[i]
        J[gap_row, p_column + i] -= 2 * Vw[i]
    J[gap_row, tau_column] -= dot(w, v)
    c_w = combination(atx(V, p), 2.0, v, 2 * tau)
    _add_block(J, np.array([gap_row]), w_columns, atb(_as_column(c_w), Jw), -1.0)

    # F_x1 = mu w; F_x2 = W l - lambda x; F_n = w . v - 1
    _add_block(J, _span(kernel_row, n), w_columns, ab(mu, Jw), 1.0)
    _add_kron(J, eigen_rows, K_transposed_columns, W, transpose(_as_column(v2)), 1.0)
    _add_kron(J, eigen_rows, W_columns, eye, transpose(_as_column(ell)), 1.0)
    for i in range(n):
        J[eigen_row + i, lam_column] -= x[i]
        J[eigen_row + i, x_column + i] -= lam
    _add_block(J, eigen_rows, w_columns, ab(W, Jl), 1.0)
    _add_block(J, np.array([norm_row]), w_columns, atb(_as_column(v), Jw), 2.0)
    return F, J


@kernel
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
