"""How the robust program's optimality system (`robust_kkt`) is solved: where Newton starts, when it
changes regime, what is accepted.

Per batch element, in order, until one attempt is certified:

1. Warm start (when given): the previous solution's unknowns in its regime.
2. Regime 1 from the nominal start: the nominal LQR gain K and cost-to-go P, W = (1 + lambda) x
   the nominal closed loop's stationary covariance under unit noise, and lambda the larger of
   the scale at which the gap's terms balance, trace(P) = trace(P mu Xi D^-1 Xi mu^T) / lambda^2,
   and a margin (3) times lambda_max(D^-1 Xi) so that the start is well inside
   lambda D - Xi > 0 (doubled until it is). Damped Newton keeps W > 0 and lambda D - Xi > 0.
   Measured: a start on the boundary's side (the balance scale alone) lost a third of the
   paper-setting problems to iterates that hug the boundary.
3. Regime 2 from where regime 1 stopped at the boundary lambda D - Xi ~ singular (its full step
   cut by that boundary twice in a row, lambda_min / lambda_max < 1e-2): v the eigenvector of
   lambda_min(lambda D - Xi), scaled so v^T D v = 1, x = (D v)[:n]; K, W, lambda kept; the dual
   unknowns (P, p, tau) from the dual equations, which are linear in them (least squares). Then
   Newton on the regime-2 system.
4. Steps 2 and 3 again from a start ten times the lambda margin, for what is left: problems
   near the edge of feasibility (bound several times the nominal cost) converge from there.

Elements no attempt certifies are left to the caller (the SDP fallback).
"""

from dataclasses import dataclass

import torch

from robustlqr.errors import RobustLQRError
from robustlqr.implicit import stein_doubling
from robustlqr.layers import _newton, robust_kkt
from robustlqr.layers.dare import dare_lqr
from robustlqr.layers.robust_kkt import REGULAR, SINGULAR

NEWTON_TOLERANCE = 1e-11
MAX_ITERATIONS = {REGULAR: 20, SINGULAR: 20}
BOUNDARY_RATIO = 1e-2
MAX_LAMBDA_DOUBLINGS = 60
START_MARGINS = (3.0, 10.0)


@dataclass
class KKTPoint:
    """Certified optima of the unit-noise program, per batch element: the packed unknowns of the
    element's regime (`robust_kkt.pack`), the regime (0 where not certified) and the LU factors of
    the system's Jacobian there (for the implicit-function backward pass)."""

    z: dict[int, torch.Tensor]  # regime -> (B, size(regime)); rows of other regimes are zero
    regime: torch.Tensor  # (B,) int64: REGULAR, SINGULAR or 0
    lu: dict[int, tuple[torch.Tensor, torch.Tensor]]
    iterations: torch.Tensor  # (B,) Jacobians computed


def _cholesky_ok(matrix: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cholesky_ex(matrix)[1] == 0


def _regular_admissible(z, mu, D, Q, R) -> torch.Tensor:
    n, m = Q.shape[-1], R.shape[-1]
    u = robust_kkt.unpack(z, n, m, REGULAR)
    L = torch.cat([torch.eye(n, dtype=z.dtype, device=z.device).expand(len(z), n, n), u.K], dim=-2)
    Xi = L @ u.W @ L.mT
    return _cholesky_ok(u.W) & _cholesky_ok(u.lam[:, None, None] * D - Xi)


def _singular_admissible(z, mu, D, Q, R) -> torch.Tensor:
    n, m = Q.shape[-1], R.shape[-1]
    u = robust_kkt.unpack(z, n, m, SINGULAR)
    return _cholesky_ok(u.W) & (u.lam > 0)


def _set_block(z, D, n, m) -> torch.Tensor:
    u = robust_kkt.unpack(z, n, m, REGULAR)
    L = torch.cat([torch.eye(n, dtype=z.dtype, device=z.device).expand(len(z), n, n), u.K], dim=-2)
    return u.lam[:, None, None] * D - L @ u.W @ L.mT


def _near_singular(z, mu, D, Q, R) -> torch.Tensor:
    eigenvalues = torch.linalg.eigvalsh(_set_block(z, D, Q.shape[-1], R.shape[-1]))
    return eigenvalues[:, 0] < BOUNDARY_RATIO * eigenvalues[:, -1]


def nominal_start(mu, D, Q, R, margin: float = START_MARGINS[0]) -> torch.Tensor | None:
    """Regime-1 unknowns at the nominal start (module docstring); None where the nominal LQR
    problem itself cannot be solved (the caller falls back)."""
    n = Q.shape[-1]
    A, B = mu[..., :n], mu[..., n:]
    try:
        nominal = dare_lqr(A, B, Q, R)
    except RobustLQRError:
        return None
    K, P = nominal.K, nominal.P
    eye = torch.eye(n, dtype=mu.dtype, device=mu.device).expand_as(P)
    A_cl = A + B @ K
    W, converged = stein_doubling(A_cl, eye.clone())
    if not bool(converged.all()):
        return None
    L = torch.cat([eye, K], dim=-2)
    Xi = L @ W @ L.mT
    c = ((P * (mu @ Xi @ torch.linalg.solve(D, Xi @ mu.mT))).sum((-2, -1)) / _trace(P)).clamp_min(0).sqrt()
    D_half_inverse = torch.linalg.inv(torch.linalg.cholesky(D))
    spread = torch.linalg.eigvalsh(D_half_inverse @ Xi @ D_half_inverse.mT)[:, -1]
    lam = torch.maximum(c, margin * spread)
    W = (1 + lam)[:, None, None] * W
    for _ in range(MAX_LAMBDA_DOUBLINGS):
        inside = _cholesky_ok(lam[:, None, None] * D - L @ W @ L.mT)
        if bool(inside.all()):
            break
        lam = torch.where(inside, lam, 2 * lam)
    return robust_kkt.pack(robust_kkt.Unknowns(K, W, P, lam))


def _trace(matrix: torch.Tensor) -> torch.Tensor:
    return matrix.diagonal(dim1=-2, dim2=-1).sum(-1)


def switch_to_singular(z_regular, mu, D, Q, R) -> torch.Tensor:
    """Regime-2 unknowns from a regime-1 iterate near the boundary (module docstring, step 3)."""
    n, m = Q.shape[-1], R.shape[-1]
    u = robust_kkt.unpack(z_regular, n, m, REGULAR)
    _, vectors = torch.linalg.eigh(_set_block(z_regular, D, n, m))
    g = vectors[..., 0]
    v = g / (g * (D @ g[..., None])[..., 0]).sum(-1, keepdim=True).sqrt()
    x = (D @ v[..., None])[..., :n, 0]
    zeros = torch.zeros_like(x)
    start = robust_kkt.Unknowns(u.K, u.W, torch.zeros_like(u.P), u.lam, x, zeros, zeros[..., 0])
    z = robust_kkt.pack(start)
    F, J = JACOBIANS[SINGULAR](z, mu, D, Q, R)
    t = n * (n + 1) // 2
    dual_rows = torch.cat([torch.arange(m * n + t), torch.tensor([m * n + 2 * t])]).to(z.device)
    dual_columns = torch.cat(
        [
            torch.arange(m * n + t, m * n + 2 * t),
            torch.arange(m * n + 2 * t + 1 + n, m * n + 2 * t + 2 + 2 * n),
        ]
    ).to(z.device)
    A = J[:, dual_rows][:, :, dual_columns]
    solution = -(torch.linalg.pinv(A) @ F[:, dual_rows, None])[..., 0]
    z = z.clone()
    z[:, dual_columns] = solution
    return z


def _regular_residual(z, mu, D, Q, R):
    return robust_kkt.residual(z, mu, D, Q, R, REGULAR)


def _singular_residual(z, mu, D, Q, R):
    return robust_kkt.residual(z, mu, D, Q, R, SINGULAR)


RESIDUALS = {REGULAR: _regular_residual, SINGULAR: _singular_residual}
JACOBIANS = {
    REGULAR: robust_kkt.regular_jacobian,
    SINGULAR: _newton.forward_mode_jacobian(_singular_residual),
}
ADMISSIBLE = {REGULAR: _regular_admissible, SINGULAR: _singular_admissible}


def solve(mu, D, Q, R, warm: KKTPoint | None = None) -> KKTPoint:
    """Certified optima where the attempts of the module docstring find them."""
    batch, n, m = len(mu), Q.shape[-1], R.shape[-1]
    theta = (mu, D, Q, R)
    point = KKTPoint(
        z={r: mu.new_zeros(batch, robust_kkt.size(n, m, r)) for r in (REGULAR, SINGULAR)},
        regime=torch.zeros(batch, dtype=torch.int64, device=mu.device),
        lu={
            r: (
                mu.new_zeros(batch, robust_kkt.size(n, m, r), robust_kkt.size(n, m, r)),
                torch.zeros(batch, robust_kkt.size(n, m, r), dtype=torch.int32, device=mu.device),
            )
            for r in (REGULAR, SINGULAR)
        },
        iterations=torch.zeros(batch, dtype=torch.int64, device=mu.device),
    )

    def attempt(regime: int, elements: torch.Tensor, z0: torch.Tensor, boundary=None) -> _newton.NewtonResult:
        th = tuple(t[elements] for t in theta)
        result = _newton.solve(
            RESIDUALS[regime],
            JACOBIANS[regime],
            z0,
            th,
            ADMISSIBLE[regime],
            tolerance=NEWTON_TOLERANCE,
            max_iterations=MAX_ITERATIONS[regime],
            stop_at_boundary=boundary,
        )
        point.iterations[elements] += result.iterations
        certified = result.factored & robust_kkt.certify(result.z, *th, regime)
        kept = elements[certified]
        point.z[regime][kept] = result.z[certified]
        point.lu[regime][0][kept] = result.lu[certified]
        point.lu[regime][1][kept] = result.pivots[certified]
        point.regime[kept] = regime
        return result

    if warm is not None:
        for regime in (REGULAR, SINGULAR):
            elements = torch.nonzero(warm.regime == regime)[:, 0]
            if len(elements):
                z0 = warm.z[regime][elements]
                inside = ADMISSIBLE[regime](z0, *(t[elements] for t in theta))
                if bool(inside.any()):
                    attempt(regime, elements[inside], z0[inside])

    for margin in START_MARGINS:
        unsolved = torch.nonzero(point.regime == 0)[:, 0]
        if len(unsolved) == 0:
            break
        th = tuple(t[unsolved] for t in theta)
        z0 = nominal_start(*th, margin=margin)
        if z0 is None:
            break
        result = attempt(REGULAR, unsolved, z0, boundary=_near_singular)
        near = (point.regime[unsolved] == 0) & _near_singular(result.z, *th)
        if bool(near.any()):
            elements = unsolved[near]
            attempt(SINGULAR, elements, switch_to_singular(result.z[near], *(t[elements] for t in theta)))
    return point
