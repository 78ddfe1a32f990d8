"""The regime-1 residual of the robust program and its Jacobian, compiled, for one problem: the
same functions as `robust_kkt.residual` and `robust_kkt.regular_jacobian` (which derive them and
are the reference: a test holds the two equal), on numpy arrays, without torch's cost per
operation. The packing of the unknowns z and the order of the residual's rows are
`robust_kkt`'s.

Every function takes z (N,), mu (n, n+m), D (n+m, n+m), Q (n, n), R (m, m), float64.

The algebra is `_kernel_algebra`'s loops, and the Jacobian is written entry by entry rather than as
a sum of Kronecker blocks, for the same reason: at these sizes numpy's temporaries and the calls
into BLAS cost more than the arithmetic. L = [I; K] is read as its two blocks, so no product runs
over the identity's zeros.
"""

import numpy as np

from robustlqr.layers import _kernel_lapack
from robustlqr.layers._kernel_algebra import (
    ab,
    abt,
    add_to,
    all_finite,
    atb,
    block_from,
    inner,
    max_abs,
    positive_definite,
    symmetric_inverse,
    transpose,
)
from robustlqr.layers._kernel_cache import kernel
from robustlqr.layers.robust_kkt import DEFINITENESS_TOLERANCE, GAP_TOLERANCE, RESIDUAL_TOLERANCE


@kernel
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


@kernel
def pack_upper(matrix, out):
    """The upper triangle of `matrix`, row by row, into `out`."""
    n = matrix.shape[0]
    index = 0
    for i in range(n):
        for j in range(i, n):
            out[index] = matrix[i, j]
            index += 1


@kernel
def unknowns(z, n, m):
    """(K, W, P, lambda) of packed z."""
    t = n * (n + 1) // 2
    K = np.empty((m, n))
    for a in range(m):
        for j in range(n):
            K[a, j] = z[a * n + j]
    W = unpack_symmetric(z[m * n : m * n + t], n)
    P = unpack_symmetric(z[m * n + t : m * n + 2 * t], n)
    return K, W, P, z[m * n + 2 * t]


@kernel
def stacked_gain(K, n):
    """L = [I; K]."""
    m = K.shape[0]
    L = np.zeros((n + m, n))
    for i in range(n):
        L[i, i] = 1.0
    L[n:, :] = K
    return L


@kernel
def _times_gain(X, K):
    """X L (X r x (n+m))."""
    m, n = K.shape
    out = np.empty((X.shape[0], n))
    for i in range(X.shape[0]):
        for j in range(n):
            out[i, j] = X[i, j]
        for a in range(m):
            x = X[i, n + a]
            for j in range(n):
                out[i, j] += x * K[a, j]
    return out


@kernel
def _gain_transposed_times(K, X):
    """L^T X (X (n+m) x c)."""
    m, n = K.shape
    out = np.empty((n, X.shape[1]))
    for i in range(n):
        for j in range(X.shape[1]):
            out[i, j] = X[i, j]
    for a in range(m):
        for i in range(n):
            k = K[a, i]
            for j in range(X.shape[1]):
                out[i, j] += k * X[n + a, j]
    return out


@kernel
def _gain_covariance(K, W):
    """Xi = L W L^T = [[W, (K W)^T], [K W, K W K^T]], symmetric by construction (the block tests
    below read one triangle)."""
    m, n = K.shape
    Xi = np.zeros((n + m, n + m))
    for i in range(n):
        for j in range(n):
            Xi[i, j] = W[i, j]
    for a in range(m):
        for q in range(n):
            k = K[a, q]
            for j in range(n):
                Xi[n + a, j] += k * W[q, j]
        for j in range(n):
            Xi[j, n + a] = Xi[n + a, j]
        for b in range(a + 1):
            total = 0.0
            for q in range(n):
                total += Xi[n + a, q] * K[b, q]
            Xi[n + a, n + b] = total
            Xi[n + b, n + a] = total
    return Xi


@kernel
def _set_block(lam, D, Xi):
    """lambda D - Xi."""
    block = np.empty_like(Xi)
    for i in range(Xi.shape[0]):
        for j in range(Xi.shape[1]):
            block[i, j] = lam * D[i, j] - Xi[i, j]
    return block


@kernel
def admissible(z, mu, D, Q, R):
    """Whether z is where regime-1 Newton keeps its iterates: W > 0 and lambda D - Xi > 0."""
    n, m = Q.shape[0], R.shape[0]
    K, W, _, lam = unknowns(z, n, m)
    return positive_definite(W) and positive_definite(_set_block(lam, D, _gain_covariance(K, W)))


@kernel
def _derived(z, mu, D, Q, R):
    """F(z) and what the Jacobian and the certificate share with it (`robust_kkt.derive`,
    regime 1): (F, ok, K, W, P, lambda, Xi, lambda D - Xi, Gamma, V, mu_w = mu - V = [A_w, B],
    A = mu_w L, P A, A^T P A, B^T P A, V D, V D V^T); ok is False, and F NaN, where lambda D - Xi
    is singular. F by the closed forms of `robust_kkt.regular_jacobian`'s docstring: S L = 0
    reads F_K = R K + B^T P A and F_P = Q + K^T R K - P + A^T P A, and trace(D Z_22) is
    <P, V D V^T>."""
    n, m = Q.shape[0], R.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    K, W, P, lam = unknowns(z, n, m)
    Xi = _gain_covariance(K, W)
    set_block = _set_block(lam, D, Xi)
    Gamma, ok = symmetric_inverse(set_block)
    mu_Xi = ab(mu, Xi)
    V = ab(mu_Xi, Gamma)
    mu_w = np.empty_like(V)
    for i in range(n):
        for j in range(n + m):
            V[i, j] = -V[i, j]
            mu_w[i, j] = mu[i, j] - V[i, j]
    A = _times_gain(mu_w, K)
    PA, RK = ab(P, A), ab(R, K)
    AtPA = atb(A, PA)
    BtPA = np.zeros((m, n))
    for i in range(n):
        for a in range(m):
            B_ia = mu_w[i, n + a]
            for j in range(n):
                BtPA[a, j] += B_ia * PA[i, j]
    VD = ab(V, D)
    VDV = abt(VD, V)

    F = np.empty(mn + 2 * t + 1)
    for a in range(m):
        for j in range(n):
            F[a * n + j] = RK[a, j] + BtPA[a, j]
    index = mn
    for i in range(n):
        for j in range(i, n):
            KtRK = 0.0
            for a in range(m):
                KtRK += K[a, i] * RK[a, j]
            worst_case = 0.0  # mu_w Xi mu^T
            for c in range(n + m):
                worst_case += mu_w[i, c] * mu_Xi[j, c]
            F[index] = Q[i, j] + KtRK - P[i, j] + AtPA[i, j]
            F[index + t] = W[i, j] - worst_case - (1 + lam if i == j else 0.0)
            index += 1
    F[mn + 2 * t] = np.trace(P) - inner(P, VDV)
    if not ok:
        F[:] = np.nan
    return F, ok, K, W, P, lam, Xi, set_block, Gamma, V, mu_w, A, PA, AtPA, BtPA, VD, VDV


@kernel
def residual(z, mu, D, Q, R):
    """F(z), as `robust_kkt.residual` in regime 1; NaN where lambda D - Xi is singular."""
    return _derived(z, mu, D, Q, R)[0]


# The Jacobian's rows, entry by entry, from the factors of `robust_kkt.regular_jacobian` (whose
# docstring derives them; its Kronecker blocks summed): mu_w = [A_w, B], A = A_w + B K,
# H = L^T Gamma L, h = L^T Gamma J2^T, g = J2 Gamma J2^T. The column of a packed W_pq or P_pq
# (p < q) collects the terms of both (p, q) and (q, p), the entries of the symmetric matrix it
# stands for. The factors come transposed where that makes the innermost loops run along rows.


@kernel
def _gain_rows(J, Gamma, H, hT, At, Bt, R, AtPA, BtPA, BtPB, AtPAW, HW, hTW, BtPAW, FK_lam):
    """J's rows of F_K: d F_K[a, j] / d K[b, l] = g_ab (A^T P A W)_jl + (B^T P B)_ab (H W)_jl
    + (A^T P B)_jb (h^T W)_al + h_jb (B^T P A W)_al + S_22,ab delta_jl (S_22 = B^T P B + R);
    d / d W_pq = h_pa (A^T P A)_jq + (B^T P A)_ap H_jq; d / d P_pq = B_pa A_qj; d / d lambda =
    `FK_lam`."""
    n, m = At.shape[0], Bt.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    for a in range(m):
        for j in range(n):
            row = a * n + j
            for b in range(m):
                g_ab, BtPB_ab, AtPB_jb, h_jb = Gamma[n + a, n + b], BtPB[a, b], BtPA[b, j], hT[b, j]
                for l in range(n):
                    J[row, b * n + l] = (
                        g_ab * AtPAW[j, l] + BtPB_ab * HW[j, l] + AtPB_jb * hTW[a, l] + h_jb * BtPAW[a, l]
                    )
                J[row, b * n + j] += BtPB_ab + R[a, b]
            column = mn
            for p in range(n):
                J[row, column] = hT[a, p] * AtPA[j, p] + BtPA[a, p] * H[j, p]
                J[row, column + t] = Bt[a, p] * At[j, p]
                for q in range(p + 1, n):
                    J[row, column + q - p] = (
                        hT[a, p] * AtPA[j, q]
                        + BtPA[a, p] * H[j, q]
                        + hT[a, q] * AtPA[j, p]
                        + BtPA[a, q] * H[j, p]
                    )
                    J[row, column + t + q - p] = Bt[a, p] * At[j, q] + Bt[a, q] * At[j, p]
                column += n - p
            J[row, mn + 2 * t] = FK_lam[a, j]


@kernel
def _cost_to_go_rows(J, H, hT, At, AtPA, BtPA, AtPAW, HW, F, Y_lam):
    """J's rows of F_P: dF_P = T + T^T - dP + A^T dP A, T = dK^T (S L)[n:] + dA^T P A, with
    d T_ij / d K[b, l] = h_ib (A^T P A W)_jl + (H W)_il (A^T P B)_jb + delta_il F_K[b, j] (F_K
    read from `F`), d T_ij / d W_pq = H_ip (A^T P A)_jq, d T / d lambda = `Y_lam`."""
    n, m = At.shape[0], hT.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    row = mn
    for i in range(n):
        for j in range(i, n):
            for b in range(m):
                h_ib, h_jb, AtPB_ib, AtPB_jb = hT[b, i], hT[b, j], BtPA[b, i], BtPA[b, j]
                for l in range(n):
                    J[row, b * n + l] = (
                        h_ib * AtPAW[j, l] + HW[i, l] * AtPB_jb + h_jb * AtPAW[i, l] + HW[j, l] * AtPB_ib
                    )
                J[row, b * n + i] += F[b * n + j]
                J[row, b * n + j] += F[b * n + i]
            column = mn
            for p in range(n):
                J[row, column] = H[i, p] * AtPA[j, p] + H[j, p] * AtPA[i, p]
                J[row, column + t] = At[i, p] * At[j, p]
                for q in range(p + 1, n):
                    J[row, column + q - p] = (
                        H[i, p] * AtPA[j, q]
                        + H[j, p] * AtPA[i, q]
                        + H[i, q] * AtPA[j, p]
                        + H[j, q] * AtPA[i, p]
                    )
                    J[row, column + t + q - p] = At[i, p] * At[j, q] + At[i, q] * At[j, p]
                column += n - p
            J[row, row + t] -= 1.0  # -dP: F_P's packed rows are in P's packed order
            J[row, mn + 2 * t] = Y_lam[i, j] + Y_lam[j, i]
            row += 1


@kernel
def _covariance_rows(J, A, B, AW, VDV):
    """J's rows of F_W: dF_W = dW + d lambda (V D V^T - I) - (B dK W A^T + A W dK^T B^T
    + A dW A^T), so d F_W,ij / d K[b, l] = -B_ib (A W)_jl - B_jb (A W)_il and d / d W_pq =
    delta_ip delta_jq - A_ip A_jq; none on P."""
    n, m = A.shape[0], B.shape[1]
    mn, t = m * n, n * (n + 1) // 2
    row = mn + t
    for i in range(n):
        for j in range(i, n):
            for b in range(m):
                B_ib, B_jb = B[i, b], B[j, b]
                for l in range(n):
                    J[row, b * n + l] = -(B_ib * AW[j, l] + B_jb * AW[i, l])
            column = mn
            for p in range(n):
                J[row, column] = -A[i, p] * A[j, p]
                for q in range(p + 1, n):
                    J[row, column + q - p] = -(A[i, p] * A[j, q] + A[i, q] * A[j, p])
                column += n - p
            J[row, row - t] += 1.0  # dW: F_W's packed rows are in W's packed order
            J[row, mn + t : mn + 2 * t] = 0.0
            J[row, mn + 2 * t] = VDV[i, j] - (1.0 if i == j else 0.0)
            row += 1


@kernel
def _gap_row(J, half_K, half_W, VDV, half_lam):
    """J's row of the gap: dF_l = trace(dP) - trace(V D V^T dP) + 2 <P V D, d mu_w>, whose
    d / d K is 2 `half_K`, d / d W 2 d <`half_W`, W> / d W and d / d lambda 2 `half_lam`."""
    n, m = VDV.shape[0], half_K.shape[0]
    mn, t = m * n, n * (n + 1) // 2
    row = mn + 2 * t
    for a in range(m):
        for j in range(n):
            J[row, a * n + j] = 2 * half_K[a, j]
    column = mn
    for p in range(n):
        J[row, column] = 2 * half_W[p, p]
        J[row, column + t] = 1.0 - VDV[p, p]
        for q in range(p + 1, n):
            J[row, column + q - p] = 2 * (half_W[p, q] + half_W[q, p])
            J[row, column + t + q - p] = -VDV[p, q] - VDV[q, p]
        column += n - p
    J[row, mn + 2 * t] = 2 * half_lam


@kernel
def jacobian(z, mu, D, Q, R):
    """(F, dF/dz) in regime 1, as `robust_kkt.regular_jacobian` (its docstring derives the
    blocks); F is NaN where lambda D - Xi is singular."""
    n, m = Q.shape[0], R.shape[0]
    N = m * n + n * (n + 1) + 1
    F, ok, K, W, P, _, _, _, Gamma, _, mu_w, A, PA, AtPA, BtPA, VD, VDV = _derived(z, mu, D, Q, R)
    if not ok:
        return F, np.zeros((N, N))
    B = block_from(mu_w, 0, n)
    Gamma_L = _times_gain(Gamma, K)
    H, hT = _gain_transposed_times(K, Gamma_L), block_from(Gamma_L, n, 0)  # Gamma is symmetric
    VDG = ab(VD, Gamma)
    dA_lam, dB_lam = _times_gain(VDG, K), block_from(VDG, 0, n)
    AW, BtP = ab(A, W), atb(B, P)
    FK_lam = atb(dB_lam, PA)
    add_to(FK_lam, ab(BtP, dA_lam), 1.0)
    PVDG = ab(P, VDG)
    PVDGL = _times_gain(PVDG, K)
    half_gap_K = ab(atb(B, PVDGL), W)
    add_to(half_gap_K, atb(block_from(PVDG, 0, n), AW), 1.0)
    AtPAW, HW, hTW, BtPAW = ab(AtPA, W), ab(H, W), ab(hT, W), ab(BtP, AW)
    At, Bt = transpose(A), transpose(B)

    J = np.empty((N, N))
    _gain_rows(J, Gamma, H, hT, At, Bt, R, AtPA, BtPA, ab(BtP, B), AtPAW, HW, hTW, BtPAW, FK_lam)
    _cost_to_go_rows(J, H, hT, At, AtPA, BtPA, AtPAW, HW, F, atb(dA_lam, PA))
    _covariance_rows(J, A, B, AW, VDV)
    _gap_row(J, half_gap_K, atb(A, PVDGL), VDV, inner(PVDG, VD))
    return F, J


@kernel
def min_eigenvalue_relative(matrix, index):
    """The index-th smallest eigenvalue of matrix's symmetric part over its largest entry's
    magnitude (`robust_kkt.min_eigenvalue_relative`)."""
    symmetric = np.empty_like(matrix)
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            symmetric[i, j] = (matrix[i, j] + matrix[j, i]) / 2
    scale = max(max_abs(symmetric), np.finfo(np.float64).tiny)
    return _kernel_lapack.symmetric_eigenvalues(symmetric)[index] / scale


@kernel
def lmi_matrix(mu, D, Xi, lam):
    """The program's M, PSD at a feasible point (`robust_kkt.lmi_matrix`)."""
    n, k = mu.shape
    M = np.empty((n + k, n + k))
    mu_Xi = ab(mu, Xi)
    top_left = abt(mu_Xi, mu)
    for i in range(n):
        for j in range(n):
            M[i, j] = Xi[i, j] - top_left[i, j] - (lam + 1 if i == j else 0.0)
        for j in range(k):
            M[i, n + j] = mu_Xi[i, j]
            M[n + j, i] = mu_Xi[i, j]
    for i in range(k):
        for j in range(k):
            M[n + i, n + j] = lam * D[i, j] - Xi[i, j]
    return M


@kernel
def certified_point(z, F, W, dual, Xi, lam, set_block_ok, S, mu, D, Q, R):
    """The certificate's checks shared by both regimes (`robust_kkt.certify`), given the residual
    F at z, the dual block (P, or [[P, p], [p^T, tau]]) and whether lambda D - Xi passed its
    regime's test."""
    n = Q.shape[0]
    tol = DEFINITENESS_TOLERANCE
    if not (all_finite(z) and all_finite(F)):
        return False
    primal_cost = 0.0
    for i in range(n):
        for j in range(n):
            primal_cost += Q[i, j] * Xi[i, j]
    for i in range(R.shape[0]):
        for j in range(R.shape[0]):
            primal_cost += R[i, j] * Xi[n + i, n + j]
    dual_cost = np.trace(dual[:n, :n])
    return (
        max_abs(F) <= RESIDUAL_TOLERANCE * (1 + max_abs(z))
        and set_block_ok
        and min_eigenvalue_relative(W, 0) > tol
        and min_eigenvalue_relative(dual, 0) >= -tol
        and min_eigenvalue_relative(block_from(S, n, n), 0) > tol
        and min_eigenvalue_relative(lmi_matrix(mu, D, Xi, lam), 0) >= -tol
        and abs(primal_cost - dual_cost) <= GAP_TOLERANCE * abs(dual_cost)
    )


@kernel
def certify(z, mu, D, Q, R):
    """True where z is certified the global optimum in regime 1 (`robust_kkt.certify`)."""
    if not all_finite(z):
        return False
    F, ok, _, W, P, lam, Xi, set_block, _, _, mu_w, _, _, _, _, _, _ = _derived(z, mu, D, Q, R)
    if not ok:
        return False
    n = W.shape[0]
    S = atb(mu_w, ab(P, mu_w))  # + blkdiag(Q - P, R): `robust_kkt.derive`'s sum where Z_12 = P V
    for i in range(n):
        for j in range(n):
            S[i, j] += Q[i, j] - P[i, j]
    for i in range(R.shape[0]):
        for j in range(R.shape[0]):
            S[n + i, n + j] += R[i, j]
    set_block_ok = min_eigenvalue_relative(set_block, 0) > DEFINITENESS_TOLERANCE
    return certified_point(z, F, W, P, Xi, lam, set_block_ok, S, mu, D, Q, R)
