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
triangles of W and P, then lambda (and, in regime 2, x, p, tau). Every function here takes a
flat batch (B, ...) of problems mu (B, n, n+m), D (B, n+m, n+m), Q (B, n, n), R (B, m, m).
"""

import functools
from dataclasses import dataclass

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
    parts = [u.K.flatten(-2), pack_symmetric(u.W), pack_symmetric(u.P), u.lam[..., None]]
    if u.x is not None:
        parts += [u.x, u.p, u.tau[..., None]]
    return torch.cat(parts, dim=-1)


@dataclass(frozen=True)
class Derived:
    """What the residual, the certificate and the gradients share: L = [I; K], Xi, the block
    lambda D - Xi, the multiplier V and the dual blocks Z_12, Z_22, S."""

    L: torch.Tensor
    Xi: torch.Tensor
    set_block: torch.Tensor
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


def derive(u: Unknowns, mu, D, Q, R) -> Derived:
    n, m = u.K.shape[-1], u.K.shape[-2]
    eye = torch.eye(n, dtype=mu.dtype, device=mu.device).expand(*u.K.shape[:-2], n, n)
    L = torch.cat([eye, u.K], dim=-2)
    Xi = L @ u.W @ L.mT
    set_block = u.lam[..., None, None] * D - Xi
    # inv, not solve: batched forward-mode derivatives through linalg.solve were seen wrong
    # for batch elements after the first (torch 2.13, under vmap); inv has no such history.
    if u.x is None:
        v = E = None
        V = -mu @ Xi @ torch.linalg.inv(set_block)
        Z12 = u.P @ V
        Z22 = V.mT @ Z12
    else:
        D_inverse = torch.linalg.inv(D)
        E = L.mT @ D_inverse @ L
        w = _bmv(L, u.x)  # u = L x in the module docstring
        v = _bmv(D_inverse, w)
        V = -mu @ Xi @ torch.linalg.inv(set_block + w[..., :, None] * w[..., None, :])
        pv = u.p[..., :, None] * v[..., None, :]
        Z12 = u.P @ V + pv
        Z22 = (
            V.mT @ u.P @ V
            + V.mT @ pv
            + pv.mT @ V
            + u.tau[..., None, None] * v[..., :, None] * v[..., None, :]
        )
    S = (
        _block_diagonal(Q, R)
        - torch.nn.functional.pad(u.P, (0, m, 0, m))
        + mu.mT @ u.P @ mu
        - mu.mT @ Z12
        - Z12.mT @ mu
        + Z22
    )
    return Derived(L=L, Xi=Xi, set_block=set_block, V=V, Z12=Z12, Z22=Z22, S=S, v=v, E=E)


def residual(z: torch.Tensor, mu, D, Q, R, regime: int) -> torch.Tensor:
    """F(z; mu, D, Q, R), one row per unknown; F == 0 at the optimum of the given regime."""
    n, m = Q.shape[-1], R.shape[-1]
    u = unpack(z, n, m, regime)
    return _residual_of(u, derive(u, mu, D, Q, R), mu, D)


def _residual_of(u: Unknowns, d: Derived, mu, D) -> torch.Tensor:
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
            _bmv(u.W @ d.E, u.x) - u.lam[..., None] * u.x,
            (u.x * _bmv(d.E, u.x)).sum(-1, keepdim=True) - 1,
        ]
    return torch.cat(rows, dim=-1)


def trace(matrix: torch.Tensor) -> torch.Tensor:
    return matrix.diagonal(dim1=-2, dim2=-1).sum(-1)


def min_eigenvalue_relative(matrix: torch.Tensor, index: int = 0) -> torch.Tensor:
    matrix = (matrix + matrix.mT) / 2
    scale = matrix.abs().amax(dim=(-2, -1)).clamp_min(torch.finfo(matrix.dtype).tiny)
    return torch.linalg.eigvalsh(matrix)[..., index] / scale


def certify(z: torch.Tensor, mu, D, Q, R, regime: int) -> torch.Tensor:
    """True where z is certified the global optimum (module docstring); (B,) bool."""
    n, m = Q.shape[-1], R.shape[-1]
    finite = torch.isfinite(z).all(-1)
    z = torch.where(finite[:, None], z, torch.zeros_like(z))
    u = unpack(z, n, m, regime)
    d = derive(u, mu, D, Q, R)
    F = residual(z, mu, D, Q, R, regime)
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
            [torch.cat([u.P, u.p[..., :, None]], -1), torch.cat([u.p, u.tau[..., None]], -1)[..., None, :]],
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


def lmi_matrix(mu, D, Xi, lam) -> torch.Tensor:
    """The program's M, PSD at a feasible point."""
    n = mu.shape[-2]
    eye = torch.eye(n, dtype=mu.dtype, device=mu.device)
    top = torch.cat([Xi[..., :n, :n] - mu @ Xi @ mu.mT - (lam + 1)[..., None, None] * eye, mu @ Xi], dim=-1)
    bottom = torch.cat([Xi @ mu.mT, lam[..., None, None] * D - Xi], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def cost_gradients(z: torch.Tensor, mu, D, Q, R, regime: int) -> tuple[torch.Tensor, ...]:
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


def _plus_transpose(G: torch.Tensor, size: int) -> torch.Tensor:
    """Rows of vec(Y) -> rows of vec(Y + Y^T), for G = d vec(Y) / dz with Y (size x size)."""
    columns = G.shape[-1]
    blocks = G.reshape(*G.shape[:-2], size, size, columns)
    return (blocks + blocks.transpose(-3, -2)).reshape(G.shape)


def regular_jacobian(z: torch.Tensor, mu, D, Q, R) -> tuple[torch.Tensor, torch.Tensor]:
    """F and dF/dz of the regime-1 residual, in closed form (Kronecker products of the blocks of
    the module docstring); equal to forward-mode differentiation of `residual` (a test checks
    this), at a fraction of its cost. Row-major vec throughout: vec(A X B^T) = kron(A, B) vec(X)."""
    batch = z.shape[:-1]
    n, m = Q.shape[-1], R.shape[-1]
    k = n + m
    u = unpack(z, n, m, REGULAR)
    d = derive(u, mu, D, Q, R)
    Gamma = torch.linalg.inv(d.set_block)
    mu_w = mu - d.V
    eye_n = torch.eye(n, dtype=z.dtype, device=z.device).expand(*batch, n, n)
    eye_k = torch.eye(k, dtype=z.dtype, device=z.device).expand(*batch, k, k)
    lower = torch.eye(k, dtype=z.dtype, device=z.device)[:, n:].expand(*batch, k, m)  # J2^T
    upper = torch.eye(k, dtype=z.dtype, device=z.device)[:, :n].expand(*batch, k, n)  # J1^T

    # Columns: K (m n), W (n^2, full), P (n^2, full), lambda (1); W and P are packed at the end.
    mn, nn = m * n, n * n
    columns = mn + 2 * nn + 1
    LW = d.L @ u.W
    Xi_K = _plus_transpose(_kron(lower, LW), k)
    Xi_W = _kron(d.L, d.L)
    Xi_dz = torch.cat([Xi_K, Xi_W, Xi_W.new_zeros(*batch, k * k, nn + 1)], dim=-1)
    VDG = d.V @ D @ Gamma
    lam_column = torch.zeros(columns, dtype=z.dtype, device=z.device)
    lam_column[-1] = 1.0
    mu_w_dz = _kron(mu_w, Gamma) @ Xi_dz + VDG.flatten(-2)[..., :, None] * lam_column
    P_part = _kron(mu_w.mT, mu_w.mT) - _kron(upper, upper)
    S_dz = _plus_transpose(_kron(mu_w.mT @ u.P, eye_k) @ mu_w_dz, k)
    S_dz = S_dz + torch.nn.functional.pad(P_part, (mn + nn, 1))

    SL_dz = _kron(eye_k, d.L.mT) @ S_dz + torch.nn.functional.pad(_kron(d.S @ lower, eye_n), (0, 2 * nn + 1))
    F_K_dz = SL_dz.reshape(*batch, k, n, columns)[..., n:, :, :].reshape(*batch, mn, columns)
    LtSdL = torch.nn.functional.pad(_kron(d.L.mT @ d.S @ lower, eye_n), (0, 2 * nn + 1))
    F_P_dz = _kron(d.L.mT, d.L.mT) @ S_dz + _plus_transpose(LtSdL, n)
    VDV = d.V @ D @ d.V.mT
    F_W_dz = -_kron(mu_w, mu_w) @ Xi_dz
    F_W_dz[..., mn : mn + nn] += torch.eye(nn, dtype=z.dtype, device=z.device)
    F_W_dz[..., -1] += (VDV - eye_n).flatten(-2)
    F_l_dz = 2 * (u.P @ d.V @ D).flatten(-2)[..., None, :] @ mu_w_dz
    F_l_dz[..., 0, mn + nn : mn + 2 * nn] += (eye_n - VDV).flatten(-2)

    expand, upper_rows = _symmetric_packing(n, z.dtype, z.device)
    J = torch.cat([F_K_dz, F_P_dz[..., upper_rows, :], F_W_dz[..., upper_rows, :], F_l_dz], dim=-2)
    J = torch.cat(
        [J[..., :mn], J[..., mn : mn + nn] @ expand.T, J[..., mn + nn : mn + 2 * nn] @ expand.T, J[..., -1:]],
        -1,
    )
    return _residual_of(u, d, mu, D), J


def _unit_tangents(z: torch.Tensor, n: int, m: int, regime: int) -> Unknowns:
    """The unknowns' tangents along every coordinate of z at once: each field gains a dimension
    of size N = size(n, m, regime) after the batch dimension (d field / d z_j for j < N)."""
    count = z.shape[-1]
    basis = torch.eye(count, dtype=z.dtype, device=z.device).expand(len(z), count, count)
    return unpack(basis, n, m, regime)


def _left(A: torch.Tensor, dX: torch.Tensor) -> torch.Tensor:
    """A @ dX for one primal matrix per element (B, i, j) and N tangents (B, N, j, k), as one
    matrix product per element (the tangents side by side), not B x N small ones."""
    return torch.einsum("bij,bnjk->bnik", A, dX)


def _right(dX: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
    """dX @ A for N tangents (B, N, i, j) and one primal matrix per element (B, j, k)."""
    return torch.einsum("bnij,bjk->bnik", dX, A)


def residual_and_jacobian(z: torch.Tensor, mu, D, Q, R, regime: int) -> tuple[torch.Tensor, torch.Tensor]:
    """F = residual(z, ...) and dF/dz (B, N, N), by pushing all N unit tangents of z through the
    residual's formulas at once (forward-mode differentiation written out: each line is the
    product rule of the line of `derive` / `residual` it follows; d-prefixed names are tangents,
    (B, N, ...)). A test checks it against torch's forward-mode differentiation of `residual`."""
    n, m = Q.shape[-1], R.shape[-1]
    u = unpack(z, n, m, regime)
    d = derive(u, mu, D, Q, R)
    t = _unit_tangents(z, n, m, regime)
    L, Xi, V = d.L, d.Xi, d.V

    dL = torch.nn.functional.pad(t.K, (0, 0, n, 0))
    dL_W_Lt = _right(dL, u.W @ L.mT)
    dXi = dL_W_Lt + dL_W_Lt.mT + _right(_left(L, t.W), L.mT)
    dH = t.lam[..., None, None] * D[:, None] - dXi
    if regime == REGULAR:
        H_inverse = torch.linalg.inv(d.set_block)
    else:
        D_inverse = torch.linalg.inv(D)
        x, w, v = u.x[..., None], _bmv(L, u.x)[..., None], d.v[..., None]
        dx = t.x[..., None]
        dw = _right(dL, x) + _left(L, dx)
        dv = _left(D_inverse, dw)
        dw_wt = _right(dw, w.mT)
        dH = dH + dw_wt + dw_wt.mT
        H_inverse = torch.linalg.inv(d.set_block + w @ w.mT)
    dV = -_left(mu, _right(dXi, H_inverse) - _right(_left(Xi @ H_inverse, dH), H_inverse))
    dZ12 = _right(t.P, V) + _left(u.P, dV)
    if regime == SINGULAR:
        p, tau = u.p[..., None], u.tau[:, None, None, None]
        dp = t.p[..., None]
        q = V.mT @ u.p[..., None] + u.tau[:, None, None] * v
        dq = _right(dV.mT, p) + _left(V.mT, dp) + t.tau[..., None, None] * v[:, None] + tau * dv
        dZ12 = dZ12 + _right(dp, v.mT) + _left(p, dv.mT)
        dZ22 = _right(dV.mT, d.Z12) + _left(V.mT, dZ12) + _right(dv, q.mT) + _left(v, dq.mT)
    else:
        dZ22 = _right(dV.mT, d.Z12) + _left(V.mT, dZ12)
    mu_dZ12 = _left(mu.mT, dZ12)
    dS = (
        -torch.nn.functional.pad(t.P, (0, m, 0, m))
        + _right(_left(mu.mT, t.P), mu)
        - mu_dZ12
        - mu_dZ12.mT
        + dZ22
    )
    dSL = _right(dS, L) + _left(d.S, dL)
    eye = torch.eye(n, dtype=z.dtype, device=z.device)
    d_covariance = (
        t.W - t.lam[..., None, None] * eye + _right(-_left(mu, dXi) + _left(V, dXi) + _right(dV, Xi), mu.mT)
    )
    d_gap = trace(t.P) - (D[:, None] * dZ22).sum((-2, -1))
    rows = [
        dSL[..., n:, :].flatten(-2),
        pack_symmetric(_right(dL.mT, d.S @ L) + _left(L.mT, dSL)),
        pack_symmetric(d_covariance),
        d_gap[..., None],
    ]
    if regime == SINGULAR:
        E = d.E
        dE = _right(dL.mT, D_inverse @ L)
        dE = dE + dE.mT
        lam = u.lam[:, None, None, None]
        rows += [
            _left(mu, dw)[..., 0],
            (
                _right(t.W, E @ x)
                + _left(u.W, _right(dE, x))
                + _left(u.W @ E, dx)
                - t.lam[..., None, None] * x[:, None]
                - lam * dx
            )[..., 0],
            (2 * _left(x.mT @ E, dx) + _left(x.mT, _right(dE, x)))[..., 0],
        ]
    J = torch.cat(rows, dim=-1).mT  # rows were (B, N tangents, equations)
    return _residual_of(u, d, mu, D), J
