"""The robust program's optimality conditions, in closed form: the residuals Newton solves, the
certificate that proves a zero of them is the global optimum, and the dual it implies.

The program (sigma = 1; the layer scales by sigma^2 after), with mu = [A_bar, B_bar],
L = [I; K], Xi = L W L^T and Qb = blkdiag(Q, R):

    min trace(Qb Xi)  s.t.  Xi >= 0, lambda >= 0,
        M = [[W - mu Xi mu^T - (lambda + 1) I, mu Xi], [Xi mu^T, lambda D - Xi]] >= 0.

Its Lagrangian with duals Z >= 0 (for M) and S >= 0 (for Xi) gives: P = Z_11 (the dual
objective is trace(P)); stationarity in Xi, S = Qb - J1^T P J1 + mu^T P mu - mu^T Z_12
- Z_12^T mu + Z_22 (J1 = [I, 0]); in lambda, trace(P) = trace(D Z_22). At the optimum
Xi = L W L^T with W > 0, so S Xi = 0 means S L = 0, that is S = [-K^T; I] S_22 [-K, I]. Z has
its range in M's kernel. Which kernel that is depends on the block lambda D - Xi:

- Regime 1, lambda D - Xi > 0. With Gamma = (lambda D - Xi)^-1 and V = -mu Xi Gamma, M is
  singular exactly on [I; V^T], so Z = [I; V^T] P [I, V], and mu_w = mu - V = [A_w, B_w] is a
  worst-case model: K is its LQR gain and P its cost-to-go. Unknowns (K, W, P, lambda).
- Regime 2, lambda D - Xi singular along v. M >= 0 then needs mu Xi v = 0: with
  v = D^-1 L x (normalised x^T E x = 1, E = L^T D^-1 L), the kernel equations are
  W E x = lambda x and mu L x = 0 (the nominal closed loop A_bar + B_bar K is singular along
  x). Z gains a direction: Z = [I, 0; V^T, v] C [I, V; 0, v^T] with C = [[P, p], [p^T, tau]]
  and V = -mu Xi (lambda D - Xi + u u^T)^-1, u = L x. Unknowns (K, W, P, lambda, x, p, tau).

In both regimes the residual stacks S L = 0 (as (S L)[n:] and L^T S L, symmetric), M's generalised
Schur complement (the covariance equation for W) and the gap trace(P) - trace(D Z_22); regime 2
adds the kernel equations. Certificate: a zero of the residual with W > 0, lambda D - Xi >= 0
(> 0 in regime 1, one zero eigenvalue in regime 2), C >= 0 (P >= 0 in regime 1) and
S_22 > 0 is primal feasible (M >= 0 by the Schur complement), dual feasible (Z >= 0, S >= 0) and
complementary (Z M = 0, S Xi = 0), hence globally optimal: a proof, not a heuristic. The
certificate also re-checks M >= 0 and the zero gap trace(Qb Xi) = trace(P) directly.

Unknowns are packed per batch element into one vector z: K row by row, then the upper
triangles of W and P, then lambda (and, in regime 2, x, p, tau). That layout is this module's
alone: the solver and the layer go through `pack` and `unpack`, `pack_cotangent` (a cotangent
of the unknowns as one of z, for the backward pass) and `dual_indices`. Every function here
takes a flat batch (B, ...) of problems mu (B, n, n+m), D (B, n+m, n+m), Q (B, n, n), R (B, m, m).
"""

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import torch

REGULAR, SINGULAR = 1, 2
"""Regime 1: lambda D - Xi > 0. Regime 2: lambda D - Xi has a one-dimensional kernel."""

RESIDUAL_TOLERANCE = 1e-9
"""Certified: |F|_inf <= this x (1 + |z|_inf)."""
DEFINITENESS_TOLERANCE = 1e-9
"""Semidefinite blocks may have eigenvalues down to - this x their largest magnitude."""
GAP_TOLERANCE = 1e-9
"""|trace(Qb Xi) - trace(P)| <= this x trace(P)."""


def size(n: int, m: int, regime: int) -> int:
    """Number of unknowns (equals the number of equations)."""
    regular = m * n + n * (n + 1) + 1
    return regular if regime == REGULAR else regular + 2 * n + 1


@functools.cache
def _symmetric_packing(n: int, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(expand, upper): packed (n(n+1)/2) @ expand = the symmetric matrix flattened (n*n);
    flattened[..., upper] = the packed upper triangle."""
    rows, cols = torch.triu_indices(n, n, device=device)
    expand = torch.zeros(len(rows), n * n, dtype=dtype, device=device)
    entries = torch.arange(len(rows), device=device)
    expand[entries, rows * n + cols] = 1.0
    expand[entries, cols * n + rows] = 1.0
    return expand, rows * n + cols


def unpack_symmetric(packed: torch.Tensor, n: int) -> torch.Tensor:
    expand, _ = _symmetric_packing(n, packed.dtype, packed.device)
    return (packed @ expand).reshape(*packed.shape[:-1], n, n)


def pack_symmetric(matrix: torch.Tensor) -> torch.Tensor:
    n = matrix.shape[-1]
    _, upper = _symmetric_packing(n, matrix.dtype, matrix.device)
    return matrix.reshape(*matrix.shape[:-2], n * n)[..., upper]


@dataclass(frozen=True)
class Unknowns:
    """The unknowns of z, unpacked (p, tau and x are None in regime 1)."""

    K: torch.Tensor
    W: torch.Tensor
    P: torch.Tensor
    lam: torch.Tensor
    x: torch.Tensor | None = None
    p: torch.Tensor | None = None
    tau: torch.Tensor | None = None


def unpack(z: torch.Tensor, n: int, m: int, regime: int) -> Unknowns:
    """The unknowns of packed z (..., size(n, m, regime)); linear in z."""
    t = n * (n + 1) // 2
    K = z[..., : m * n].reshape(*z.shape[:-1], m, n)
    W = unpack_symmetric(z[..., m * n : m * n + t], n)
    P = unpack_symmetric(z[..., m * n + t : m * n + 2 * t], n)
    lam = z[..., m * n + 2 * t]
    if regime == REGULAR:
        return Unknowns(K, W, P, lam)
    start = m * n + 2 * t + 1
    x, p, tau = z[..., start : start + n], z[..., start + n : start + 2 * n], z[..., start + 2 * n]
    return Unknowns(K, W, P, lam, x, p, tau)


def pack(u: Unknowns) -> torch.Tensor:
    """z from its unknowns (regime 2 where x, p, tau are set); `unpack`'s inverse."""
    parts = [u.K.flatten(-2), pack_symmetric(u.W), pack_symmetric(u.P), u.lam[..., None]]
    if u.x is not None:
        parts += [u.x, cast(torch.Tensor, u.p), cast(torch.Tensor, u.tau)[..., None]]
    return torch.cat(parts, dim=-1)


def pack_cotangent(
    K_bar: torch.Tensor, W_bar: torch.Tensor, lam_bar: torch.Tensor, regime: int
) -> torch.Tensor:
    """The cotangent of z (..., size) from those of the K (..., m, n), W (..., n, n) and lambda
    (...) that `unpack` reads from it, zero for the other unknowns: the transpose of `unpack`,
    which is linear (a packed entry of W off the diagonal is read twice, so it collects both
    entries of W_bar)."""
    m, n = K_bar.shape[-2:]
    t = n * (n + 1) // 2
    expand, _ = _symmetric_packing(n, K_bar.dtype, K_bar.device)
    z_bar = K_bar.new_zeros(*K_bar.shape[:-2], size(n, m, regime))
    z_bar[..., : m * n] = K_bar.flatten(-2)
    z_bar[..., m * n : m * n + t] = W_bar.flatten(-2) @ expand.T
    z_bar[..., m * n + 2 * t] = lam_bar
    return z_bar


def dual_indices(n: int, m: int, regime: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(rows, columns): the rows of the residual that, given the primal unknowns (K, W, lambda;
    x), are affine in the dual ones (S L = 0 and the gap), and the dual unknowns' entries of z
    (P; and p, tau in regime 2)."""
    mn, t = m * n, n * (n + 1) // 2
    rows = torch.cat([torch.arange(mn + t), torch.tensor([mn + 2 * t])]).to(device)
    columns = torch.arange(mn + t, mn + 2 * t)
    if regime == SINGULAR:
        columns = torch.cat([columns, torch.arange(mn + 2 * t + 1 + n, mn + 2 * t + 2 + 2 * n)])
    return rows, columns.to(device)


@dataclass(frozen=True)
class Derived:
    """What the residual, the certificate and the gradients share: L = [I; K], Xi, the block
    lambda D - Xi, the inverse in V (Gamma = (lambda D - Xi)^-1 in regime 1,
    (lambda D - Xi + u u^T)^-1 in regime 2), the multiplier V and the dual blocks Z_12, Z_22, S."""

    L: torch.Tensor
    Xi: torch.Tensor
    set_block: torch.Tensor
    Gamma: torch.Tensor
    V: torch.Tensor
    Z12: torch.Tensor
    Z22: torch.Tensor
    S: torch.Tensor
    v: torch.Tensor | None  # regime 2: the kernel vector of lambda D - Xi
    E: torch.Tensor | None  # regime 2: L^T D^-1 L


def _block_diagonal(Q: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    n, m = Q.shape[-1], R.shape[-1]
    return torch.cat([torch.nn.functional.pad(Q, (0, m)), torch.nn.functional.pad(R, (n, 0))], dim=-2)


def _bmv(matrix: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
    return (matrix @ vector[..., None])[..., 0]


def derive(u: Unknowns, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor) -> Derived:
    n, m = u.K.shape[-1], u.K.shape[-2]
    eye = torch.eye(n, dtype=mu.dtype, device=mu.device).expand(*u.K.shape[:-2], n, n)
    L = torch.cat([eye, u.K], dim=-2)
    Xi = L @ u.W @ L.mT
    set_block = u.lam[..., None, None] * D - Xi
    # inv, not solve: batched forward-mode derivatives through linalg.solve were seen wrong
    # for batch elements after the first (torch 2.13, under vmap); inv has no such history.
    # inv_ex: a line search's trial point may make the block singular; it is rejected after.
    if u.x is None:
        v = E = None
        Gamma = torch.linalg.inv_ex(set_block)[0]
        V = -mu @ Xi @ Gamma
        Z12 = u.P @ V
        Z22 = V.mT @ Z12
    else:
        D_inverse = torch.linalg.inv(D)
        E = L.mT @ D_inverse @ L
        w = _bmv(L, u.x)  # u = L x in the module docstring
        v = _bmv(D_inverse, w)
        Gamma = torch.linalg.inv_ex(set_block + w[..., :, None] * w[..., None, :])[0]
        V = -mu @ Xi @ Gamma
        pv = cast(torch.Tensor, u.p)[..., :, None] * v[..., None, :]
        Z12 = u.P @ V + pv
        Z22 = (
            V.mT @ u.P @ V
            + V.mT @ pv
            + pv.mT @ V
            + cast(torch.Tensor, u.tau)[..., None, None] * v[..., :, None] * v[..., None, :]
        )
    S = (
        _block_diagonal(Q, R)
        - torch.nn.functional.pad(u.P, (0, m, 0, m))
        + mu.mT @ u.P @ mu
        - mu.mT @ Z12
        - Z12.mT @ mu
        + Z22
    )
    return Derived(L=L, Xi=Xi, set_block=set_block, Gamma=Gamma, V=V, Z12=Z12, Z22=Z22, S=S, v=v, E=E)


def residual(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, regime: int
) -> torch.Tensor:
    """F(z; mu, D, Q, R), one row per unknown; F == 0 at the optimum of the given regime."""
    return residual_parts(z, mu, D, Q, R, regime)[0]


def residual_parts(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, regime: int
) -> tuple[torch.Tensor, Unknowns, Derived]:
    """`residual`, with the unknowns and what `derive` made of them (for checks on the same point)."""
    n, m = Q.shape[-1], R.shape[-1]
    u = unpack(z, n, m, regime)
    d = derive(u, mu, D, Q, R)
    return _residual_of(u, d, mu, D), u, d


def _residual_of(u: Unknowns, d: Derived, mu: torch.Tensor, D: torch.Tensor) -> torch.Tensor:
    """`residual` from the unknowns and what `derive` made of them (the Jacobians share it)."""
    n = u.K.shape[-1]
    SL = d.S @ d.L
    eye = torch.eye(n, dtype=mu.dtype, device=mu.device)
    covariance = u.W - (1 + u.lam)[..., None, None] * eye - mu @ d.Xi @ mu.mT + d.V @ d.Xi @ mu.mT
    gap = trace(u.P) - trace(D @ d.Z22)
    rows = [
        SL[..., n:, :].flatten(-2),
        pack_symmetric(d.L.mT @ SL),
        pack_symmetric(covariance),
        gap[..., None],
    ]
    if u.x is not None:
        rows += [
            _bmv(mu @ d.L, u.x),
            _bmv(u.W @ cast(torch.Tensor, d.E), u.x) - u.lam[..., None] * u.x,
            (u.x * _bmv(cast(torch.Tensor, d.E), u.x)).sum(-1, keepdim=True) - 1,
        ]
    return torch.cat(rows, dim=-1)


def trace(matrix: torch.Tensor) -> torch.Tensor:
    return matrix.diagonal(dim1=-2, dim2=-1).sum(-1)


def min_eigenvalue_relative(matrix: torch.Tensor, index: int = 0) -> torch.Tensor:
    matrix = (matrix + matrix.mT) / 2
    scale = matrix.abs().amax(dim=(-2, -1)).clamp_min(torch.finfo(matrix.dtype).tiny)
    return cast(torch.Tensor, torch.linalg.eigvalsh(matrix)[..., index] / scale)


def certify(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, regime: int
) -> torch.Tensor:
    """True where z is certified the global optimum (module docstring); (B,) bool."""
    n = Q.shape[-1]
    finite = torch.isfinite(z).all(-1)
    z = torch.where(finite[:, None], z, torch.zeros_like(z))
    F, u, d = residual_parts(z, mu, D, Q, R, regime)
    small_residual = F.abs().amax(-1) <= RESIDUAL_TOLERANCE * (1 + z.abs().amax(-1))
    tol = DEFINITENESS_TOLERANCE
    if regime == REGULAR:
        set_block_ok = min_eigenvalue_relative(d.set_block) > tol
        dual = u.P
    else:
        set_block_ok = (min_eigenvalue_relative(d.set_block) >= -tol) & (
            min_eigenvalue_relative(d.set_block, 1) > tol
        )
        dual = torch.cat(
            [
                torch.cat([u.P, cast(torch.Tensor, u.p)[..., :, None]], -1),
                torch.cat([cast(torch.Tensor, u.p), cast(torch.Tensor, u.tau)[..., None]], -1)[..., None, :],
            ],
            -2,
        )
    primal_cost = (Q * d.Xi[..., :n, :n]).sum((-2, -1)) + (R * d.Xi[..., n:, n:]).sum((-2, -1))
    dual_cost = trace(u.P)
    return (
        finite
        & small_residual
        & (min_eigenvalue_relative(u.W) > tol)
        & set_block_ok
        & (min_eigenvalue_relative(dual) >= -tol)
        & (min_eigenvalue_relative(d.S[..., n:, n:]) > tol)
        & (min_eigenvalue_relative(lmi_matrix(mu, D, d.Xi, u.lam)) >= -tol)
        & ((primal_cost - dual_cost).abs() <= GAP_TOLERANCE * dual_cost.abs())
    )


def lmi_matrix(mu: torch.Tensor, D: torch.Tensor, Xi: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """The program's M, PSD at a feasible point."""
    n = mu.shape[-2]
    eye = torch.eye(n, dtype=mu.dtype, device=mu.device)
    top = torch.cat([Xi[..., :n, :n] - mu @ Xi @ mu.mT - (lam + 1)[..., None, None] * eye, mu @ Xi], dim=-1)
    bottom = torch.cat([Xi @ mu.mT, lam[..., None, None] * D - Xi], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def cost_gradients(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, regime: int
) -> tuple[torch.Tensor, ...]:
    """d trace(Qb Xi*) / d (mu, D, Q, R) by the envelope theorem: the derivative of the
    Lagrangian at the saddle point, 2 (P mu - Z_12) Xi, -lambda Z_22, W and K W K^T."""
    n, m = Q.shape[-1], R.shape[-1]
    u = unpack(z, n, m, regime)
    d = derive(u, mu, D, Q, R)
    return 2 * (u.P @ mu - d.Z12) @ d.Xi, -u.lam[..., None, None] * d.Z22, u.W, u.K @ u.W @ u.K.mT


def _kron(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Batched Kronecker product; with row-major vec, vec(A X B^T) = kron(A, B) vec(X)."""
    p, q = A.shape[-2:]
    r, s = B.shape[-2:]
    return (A[..., :, None, :, None] * B[..., None, :, None, :]).reshape(*A.shape[:-2], p * r, q * s)


@functools.cache
def _upper_rows(n: int, device: torch.device) -> torch.Tensor:
    """The rows of vec(Y) (n x n, row-major) that `pack_symmetric` keeps."""
    rows, cols = torch.triu_indices(n, n, device=device)
    return cast(torch.Tensor, rows * n + cols)


def _packed_gradient(G: torch.Tensor) -> torch.Tensor:
    """d <G, S> / d packed(S) for symmetric S, as a row (..., 1, n(n+1)/2)."""
    n = G.shape[-1]
    rows, cols = torch.triu_indices(n, n, device=G.device)
    return cast(
        torch.Tensor, (G[..., rows, cols] + (rows != cols).to(G.dtype) * G[..., cols, rows])[..., None, :]
    )


def _kron_symmetric(X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
    """d vec(X S Y^T) / d packed(S) for symmetric S: the columns of kron(X, Y) for S_ij and S_ji
    added (once on the diagonal), built from the factors' columns directly."""
    n = X.shape[-1]
    rows, cols = torch.triu_indices(n, n, device=X.device)
    r, s = X.shape[-2], Y.shape[-2]
    both = X[..., :, None, rows] * Y[..., None, :, cols]
    both = both + (rows != cols).to(X.dtype) * X[..., :, None, cols] * Y[..., None, :, rows]
    return cast(torch.Tensor, both.reshape(*both.shape[:-3], r * s, len(rows)))


def _of_transpose(G: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
    """Columns d/d vec(X^T) -> columns d/d vec(X), X (rows x cols)."""
    r = G.shape[-2]
    return G.reshape(*G.shape[:-2], r, cols, rows).transpose(-2, -1).reshape(*G.shape[:-2], r, rows * cols)


def _transpose_rows(G: torch.Tensor, r: int, s: int) -> torch.Tensor:
    """Rows of vec(Y) -> rows of vec(Y^T), for G = d vec(Y) / dz with Y (r x s)."""
    return G.reshape(*G.shape[:-2], r, s, G.shape[-1]).transpose(-3, -2).reshape(G.shape)


def _plus_transposed_rows(G: torch.Tensor, n: int) -> torch.Tensor:
    """Rows of vec(Y) -> rows of vec(Y + Y^T), for G = d vec(Y) / dz with Y (n x n)."""
    blocks = G.reshape(*G.shape[:-2], n, n, G.shape[-1])
    return (blocks + blocks.transpose(-3, -2)).reshape(G.shape)


def regular_jacobian(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """F and dF/dz of the regime-1 residual in closed form; equal to forward-mode
    differentiation of `residual` (a test checks this), at a cost of the Jacobian's size.

    In regime 1 the residual reads, with the worst-case model mu_w = mu - V = [A_w, B_w] and its
    closed loop A = A_w + B_w K (B = B_w below):
    F_K = R K + B^T P A, F_P = Q + K^T R K - P + A^T P A, F_W = W - (1 + lambda) I - mu_w Xi mu^T,
    F_l = trace(P) - trace(D V^T P V). Its differential needs d mu_w = mu_w dXi Gamma
    + d lambda V D Gamma (Gamma = (lambda D - Xi)^-1, dXi = J2^T dK W L^T + L W dK^T J2
    + L dW L^T), and every block below is a sum of Kronecker products of n- and m-sized
    factors: vec(X dU Y) = kron(X, Y^T) vec(dU) (row-major vec), with
    dA = d mu_w L = B dK W H + A W dK^T h^T + A dW H + d lambda V D Gamma L and
    dB = d mu_w J2^T = B dK W h + A W dK^T g + A dW h + d lambda V D Gamma J2^T, where
    H = L^T Gamma L, h = L^T Gamma J2^T, g = J2 Gamma J2^T. In dF_W, mu_w dXi Gamma Xi mu^T
    + mu_w dXi mu^T = mu_w dXi mu_w^T, since (I + Gamma Xi) mu^T = lambda Gamma D mu^T = mu_w^T."""
    batch = z.shape[:-1]
    n, m = Q.shape[-1], R.shape[-1]
    u = unpack(z, n, m, REGULAR)
    d = derive(u, mu, D, Q, R)
    W, P, L, Gamma = u.W, u.P, d.L, d.Gamma
    mu_w = mu - d.V
    A, B = mu_w @ L, mu_w[..., n:]
    I = torch.eye(n, dtype=z.dtype, device=z.device).expand(*batch, n, n)
    Gamma_L, Gamma_2 = Gamma @ L, Gamma[..., n:]
    H, h, g = L.mT @ Gamma_L, L.mT @ Gamma_2, Gamma_2[..., n:, :]
    VD = d.V @ D
    dA_dlam, dB_dlam = VD @ Gamma_L, VD @ Gamma_2
    AW, PA, BtP = A @ W, P @ A, B.mT @ P
    AtPA, AtPB = A.mT @ PA, PA.mT @ B

    # dF_K = dB^T P A + B^T P dA + B^T dP A + S_22 dK
    FK_K = (
        _kron(g, AtPA @ W)
        + _kron(BtP @ B, H @ W)
        + _kron(d.S[..., n:, n:], I)
        + _of_transpose(_kron(h.mT @ W, AtPB) + _kron(BtP @ AW, h), m, n)
    )
    FK_W = _kron_symmetric(h.mT, AtPA) + _kron_symmetric(BtP @ A, H)
    FK_P = _kron_symmetric(B.mT, A.mT)
    FK_l = (dB_dlam.mT @ PA + BtP @ dA_dlam).reshape(*batch, m * n, 1)
    # dF_P = T + T^T - dP + A^T dP A, T = dK^T (S L)[n:] + dA^T P A
    SL_2 = (d.S @ L)[..., n:, :]
    FP_K = _plus_transposed_rows(
        _kron(h, AtPA @ W) + _of_transpose(_kron(H @ W, AtPB) + _kron(I, SL_2.mT), m, n), n
    )
    FP_W = _plus_transposed_rows(_kron_symmetric(H, AtPA), n)
    FP_P = _kron_symmetric(A.mT, A.mT) - _kron_symmetric(I, I)
    FP_l = _plus_transposed_rows((dA_dlam.mT @ PA).reshape(*batch, n * n, 1), n)
    # dF_W = dW + d lambda (V D V^T - I) - (B dK W A^T + A W dK^T B^T + A dW A^T)
    FW_K = -_plus_transposed_rows(_kron(B, AW), n)
    FW_W = _kron_symmetric(I, I) - _kron_symmetric(A, A)
    VDV = VD @ d.V.mT
    FW_l = (VDV - I).reshape(*batch, n * n, 1)
    # dF_l = trace(dP) - trace(V D V^T dP) + 2 <P V D, d mu_w>
    PVDG = P @ VD @ Gamma
    Fl_K = 2 * (B.mT @ PVDG @ L @ W + PVDG[..., n:].mT @ AW).reshape(*batch, 1, m * n)
    Fl_W = _packed_gradient(2 * A.mT @ PVDG @ L)
    Fl_P = _packed_gradient(I - VDV)
    Fl_l = 2 * (PVDG * VD).sum((-2, -1))[..., None, None]

    upper = _upper_rows(n, z.device)
    J = torch.cat(
        [
            torch.cat([FK_K, FK_W, FK_P, FK_l], -1),
            torch.cat([FP_K, FP_W, FP_P, FP_l], -1)[..., upper, :],
            torch.cat([FW_K, FW_W, torch.zeros_like(FW_W), FW_l], -1)[..., upper, :],
            torch.cat([Fl_K, Fl_W, Fl_P, Fl_l], -1),
        ],
        -2,
    )
    return _residual_of(u, d, mu, D), J


def singular_jacobian(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """F and dF/dz of the regime-2 residual in closed form, as `regular_jacobian` (a test checks
    it against forward-mode differentiation of `residual`).

    With w = L x, v = D^-1 w, l = L^T v (= E x), Gamma = (lambda D - Xi + w w^T)^-1,
    gamma = Gamma w and mu_w = mu - V = [A_w, B_w] (A = A_w + B_w K, B = B_w below):
    F_K = R K + B^T P A - B^T p l^T - v_2 p^T A + tau v_2 l^T (v_2 = v[n:]),
    F_P = Q + K^T R K - P + A^T P A - A^T p l^T - l p^T A + tau l l^T,
    F_W = W - (1 + lambda) I - mu_w Xi mu^T,
    F_l = trace(P) - trace(D V^T P V) - 2 p^T V w - tau w^T v,
    and the kernel rows mu w, W l - lambda x, w^T v - 1. The model's differential is
    d mu_w = mu_w dXi Gamma + d lambda V D Gamma + V dw gamma^T + V w dw^T Gamma with
    dw = J2^T dK x + L dx; `of_mu_w` gives d vec(Lf mu_w Rt) for the factors each row needs,
    the vectors' differentials (dw, dv, dl' = L^T dv) are kept as explicit Jacobians (k x N).
    """
    batch = z.shape[:-1]
    n, m = Q.shape[-1], R.shape[-1]
    k, mn, t = n + m, m * n, n * (n + 1) // 2
    u = unpack(z, n, m, SINGULAR)
    d = derive(u, mu, D, Q, R)
    W, P, L, Gamma, V = u.W, u.P, d.L, d.Gamma, d.V
    I = torch.eye(n, dtype=z.dtype, device=z.device).expand(*batch, n, n)
    col: Callable[[torch.Tensor], torch.Tensor] = lambda a: a[..., :, None]  # noqa: E731
    row: Callable[[torch.Tensor], torch.Tensor] = lambda a: a[..., None, :]  # noqa: E731
    mu_w = mu - V
    A, B = mu_w @ L, mu_w[..., n:]
    # Regime 2: x, p, tau (and d.v) are set.
    x, p, tau, lam = cast(tuple[torch.Tensor, ...], (u.x, u.p, u.tau, u.lam))
    D_inverse = torch.linalg.inv(D)
    w = _bmv(L, x)
    v = cast(torch.Tensor, d.v)
    v2 = v[..., n:]
    ell = _bmv(L.mT, v)  # = E x
    gamma = _bmv(Gamma, w)
    Vw = _bmv(V, w)
    VD = V @ D

    def of_mu_w(
        Lf: torch.Tensor, Rt: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Columns (K, W, lambda, x) of d vec(Lf d mu_w Rt) / dz."""
        r, s = Lf.shape[-2], Rt.shape[-1]
        GRt = Gamma @ Rt
        K_part = (
            _kron(Lf @ B, GRt.mT @ L @ W)
            + _kron(Lf @ V[..., n:], row(_bmv(Rt.mT, gamma)).mT @ row(x))
            + _of_transpose(_kron(Lf @ (A @ W + col(Vw) @ row(x)), GRt.mT[..., :, n:]), m, n)
        )
        W_part = _kron_symmetric(Lf @ A, GRt.mT @ L)
        lam_part = (Lf @ VD @ GRt).reshape(*batch, r * s, 1)
        x_part = _kron(Lf @ V @ L, col(_bmv(Rt.mT, gamma))) + _kron(col(_bmv(Lf, Vw)), GRt.mT @ L)
        return K_part, W_part, lam_part, x_part

    widths = {"K": mn, "W": t, "P": t, "lam": 1, "x": n, "p": n, "tau": 1}

    def columns(rows: int, **blocks: torch.Tensor) -> torch.Tensor:
        """(B, rows, N) from the given column blocks (by unknown), zeros for the others."""
        return torch.cat(
            [blocks.get(name, z.new_zeros(*batch, rows, width)) for name, width in widths.items()], -1
        )

    # dw = J2^T dK x + L dx, dv = D^-1 dw, dl' = L^T dv, dv2 = J2 dv
    Jw_K = torch.cat(
        [
            z.new_zeros(*batch, n, mn),
            _kron(torch.eye(m, dtype=z.dtype, device=z.device).expand(*batch, m, m), row(x)),
        ],
        -2,
    )
    Jw = columns(k, K=Jw_K, x=L)
    Jv = D_inverse @ Jw
    Jl, Jv2 = L.mT @ Jv, Jv[..., n:, :]
    G1 = P @ A - col(p) @ row(ell)
    G2 = B.mT @ P - col(v2) @ row(p)
    g = tau[..., None] * ell - _bmv(A.mT, p)
    h2 = tau[..., None] * v2 - _bmv(B.mT, p)

    # F_K = (S L)[n:]: G2 dA' + dB'^T G1 + B^T dP A - B^T dp l^T - v2 dp^T A + h2 dl'^T + dv2 g^T
    #       + dtau v2 l^T + S_22 dK
    a = of_mu_w(G2, L)
    b: Sequence[torch.Tensor] = of_mu_w(
        G1.mT, torch.eye(k, dtype=z.dtype, device=z.device)[:, n:].expand(*batch, k, m)
    )
    b = [_transpose_rows(part, n, m) for part in b]
    FK = columns(
        mn,
        K=a[0] + b[0] + _kron(d.S[..., n:, n:], I),
        W=a[1] + b[1],
        P=_kron_symmetric(B.mT, A.mT),
        lam=a[2] + b[2],
        x=a[3] + b[3],
        p=_kron(-B.mT, col(ell)) + _kron(-col(v2), A.mT),
        tau=(col(v2) @ row(ell)).reshape(*batch, mn, 1),
    )
    FK = FK + (col(h2)[..., :, None, :] * Jl[..., None, :, :]).reshape(*batch, mn, -1)
    FK = FK + (Jv2[..., :, None, :] * g[..., None, :, None]).reshape(*batch, mn, -1)
    # F_P = L^T S L: sym(dA'^T G1 - A^T dp l^T + dl' g^T + dK^T (S L)[n:]) - dP + A^T dP A + dtau l l^T
    c: Sequence[torch.Tensor] = of_mu_w(G1.mT, L)
    c = [_transpose_rows(part, n, n) for part in c]
    SL_2 = (d.S @ L)[..., n:, :]
    T = columns(
        n * n,
        K=c[0] + _of_transpose(_kron(I, SL_2.mT), m, n),
        W=c[1],
        lam=c[2],
        x=c[3],
        p=_kron(-A.mT, col(ell)),
    ) + (Jl[..., :, None, :] * g[..., None, :, None]).reshape(*batch, n * n, -1)
    FP = _plus_transposed_rows(T, n) + columns(
        n * n,
        P=_kron_symmetric(A.mT, A.mT) - _kron_symmetric(I, I),
        tau=(col(ell) @ row(ell)).reshape(*batch, n * n, 1),
    )
    # F_W = W - (1 + lambda) I - mu_w Xi mu^T
    e = of_mu_w(I, d.Xi @ mu.mT)
    Ab, Bb = mu @ L, mu[..., n:]
    FW = columns(
        n * n,
        K=-e[0] - _kron(B, Ab @ W) - _of_transpose(_kron(A @ W, Bb), m, n),
        W=-e[1] - _kron_symmetric(A, Ab) + _kron_symmetric(I, I),
        lam=-e[2] - I.reshape(*batch, n * n, 1),
        x=-e[3],
    )
    # gap: <I - V D V^T, dP> + 2 <P V D + p w^T, d mu_w> - 2 <V w, dp> - (2 V^T p + 2 tau v) . dw
    #      - dtau w . v
    N0 = P @ VD + col(p) @ row(w)
    N0G = N0 @ Gamma
    c_w = 2 * _bmv(V.mT, p) + 2 * tau[..., None] * v
    gap = (
        columns(
            1,
            K=2
            * (
                B.mT @ N0G @ L @ W
                + N0G[..., n:].mT @ (A @ W + col(Vw) @ row(x))
                + V[..., n:].mT @ col(_bmv(N0, gamma)) @ row(x)
            ).reshape(*batch, 1, mn),
            W=_packed_gradient(2 * A.mT @ N0G @ L),
            P=_packed_gradient(I - VD @ V.mT),
            lam=2 * (N0G * VD).sum((-2, -1))[..., None, None],
            x=2 * row(_bmv((V @ L).mT, _bmv(N0, gamma)) + _bmv((N0G @ L).mT, Vw)),
            p=-2 * row(Vw),
            tau=-(w * v).sum(-1)[..., None, None],
        )
        - row(c_w) @ Jw
    )
    # F_x1 = mu w; F_x2 = W l - lambda x; F_n = w . v - 1
    F_x1 = mu @ Jw
    F_x2 = (
        columns(
            n,
            K=_of_transpose(_kron(W, row(v2)), m, n),
            W=_kron_symmetric(I, row(ell)),
            lam=-col(x),
            x=-lam[..., None, None] * I,
        )
        + W @ Jl
    )
    F_n = 2 * row(v) @ Jw
    upper = _upper_rows(n, z.device)
    J = torch.cat([FK, FP[..., upper, :], FW[..., upper, :], gap, F_x1, F_x2, F_n], -2)
    return _residual_of(u, d, mu, D), J


def jacobian(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, regime: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """F = residual(z, ...) and dF/dz (B, N, N) in the given regime."""
    if regime == REGULAR:
        return regular_jacobian(z, mu, D, Q, R)
    return singular_jacobian(z, mu, D, Q, R)
