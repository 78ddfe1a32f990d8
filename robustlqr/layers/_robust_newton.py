"""How the robust program's optimality system (`robust_kkt`) is solved: where Newton starts, when it
changes regime, what is accepted.

Per batch element, in order, until one attempt is certified:

1. Warm start (when given): the previous solution's unknowns in its regime. A previous element
   the SDP solved starts from the SDP's answer, its duals fitted (`start_from_solution`). At
   most WARM_ITERATIONS (5) Jacobians; an element whose warm start fails goes to the SDP
   without the cold attempts below: from a start that close, Newton fails on problems whose
   conditioning defeats it (measured: a cart-pole recorded in millimetres and degrees, D's
   eigenvalues spanning 8 decades, took 29 iterations from the SDP's own answer), and the
   cold attempt would only add its cost to the SDP's. Elements without a usable warm start get
   the cold attempt. Measured on a cart-pole fit (200 iterations): 5 Jacobians certify as many
   warm starts as 8 (196 of 204 calls). The warm start's LU factors (of the Jacobian at the
   previous optimum) serve Newton's first steps as chord steps (`_newton`): in a fit, about
   1.25 Jacobians per call instead of 4. An element that fell back in SDP_STREAK (2)
   consecutive calls goes to the SDP directly, Newton probing again every PROBE_PERIOD (8)-th
   call: on data that defeat Newton every time (the millimetre cart-pole above: no call
   certified in a 40-iteration fit) the attempts only doubled the layer's cost.
2. Regime 1 from the nominal start: the nominal LQR gain K and cost-to-go P, W = (1 + lambda) x
   the nominal closed loop's stationary covariance under unit noise, and lambda the larger of
   the scale at which the gap's terms balance, trace(P) = trace(P mu Xi D^-1 Xi mu^T) / lambda^2,
   and a margin (5) times lambda_max(D^-1 Xi) so that the start is well inside
   lambda D - Xi > 0 (doubled until it is). Damped Newton keeps W > 0 and lambda D - Xi > 0.
   Measured: a start on the boundary's side (the balance scale alone) lost a third of the
   paper-setting problems to iterates that hug the boundary; on the 232 problems of the SDP
   comparison a margin of 3 certified 223, 5 certified 228 (with 3% more Jacobians), 10
   certified 227 (13% more).
3. Regime 2 where regime 1 ended near the boundary (1 - lambda_max(D^-1 Xi) / lambda < 1e-2,
   e.g. its full step cut by that boundary twice in a row): v the eigenvector of
   lambda_min(lambda D - Xi), scaled so v^T D v = 1, x = (D v)[:n]; K, W, lambda kept; the dual
   unknowns (P, p, tau) fitted to the dual equations, which are affine in them (least squares).
   Then Newton on the regime-2 system.

Elements no attempt certifies within the iteration budgets are left to the caller (the SDP
fallback). A second cold attempt from a start ten times the lambda margin certified some of
them (problems near the edge of feasibility), but it cost more than the SDP does for them
(measured on the paper's batch of 128: 0.45 s for 5 elements, 2 certified; the SDP takes
0.1 s for 5), so there is none.
"""

import functools
from dataclasses import dataclass
from typing import cast

import torch

from robustlqr.errors import RobustLQRError
from robustlqr.implicit import stein_doubling
from robustlqr.layers import _kernel_newton, _newton, robust_kkt
from robustlqr.layers.dare import dare_lqr
from robustlqr.layers.robust_kkt import REGULAR, SINGULAR

NEWTON_TOLERANCE = 1e-11
MAX_ITERATIONS = {REGULAR: 15, SINGULAR: 10}
WARM_ITERATIONS = 5
BOUNDARY_RATIO = 1e-2
MAX_LAMBDA_DOUBLINGS = 60
START_MARGIN = 5.0
SDP_STREAK = 2
"""An element that fell back in this many consecutive calls goes to the SDP without Newton..."""
PROBE_PERIOD = 8
"""... except in every PROBE_PERIOD-th call, to see whether Newton works again."""


@dataclass
class Start:
    """Where Newton starts, per batch element: packed unknowns (`robust_kkt.pack`) in a regime
    (0: no start, the element starts cold), and, where `factored`, the LU factors of the
    system's Jacobian there (for chord steps; at a certified optimum, for the backward pass)."""

    z: dict[int, torch.Tensor]  # regime -> (B, size(regime)); rows of other regimes are unused
    regime: torch.Tensor  # (B,) int64: REGULAR, SINGULAR or 0
    lu: dict[int, tuple[torch.Tensor, torch.Tensor]]  # regime -> (lu, pivots)
    factored: torch.Tensor  # (B,) bool
    fallbacks: torch.Tensor  # (B,) int64: consecutive earlier calls that fell back to the SDP

    def select(self, elements: torch.Tensor) -> "Start":
        """The start of the given elements only, in their order."""
        return Start(
            {r: z[elements] for r, z in self.z.items()},
            self.regime[elements],
            {r: (lu[elements], pivots[elements]) for r, (lu, pivots) in self.lu.items()},
            self.factored[elements],
            self.fallbacks[elements],
        )


def cold_start(batch: int, n: int, m: int, like: torch.Tensor) -> Start:
    """No start for any of `batch` elements: each starts cold."""
    lu, factored = _no_factors(batch, n, m, like)
    z = {r: like.new_zeros(batch, robust_kkt.size(n, m, r)) for r in (REGULAR, SINGULAR)}
    regime = torch.zeros(batch, dtype=torch.int64, device=like.device)
    return Start(z, regime, lu, factored, torch.zeros_like(regime))


def concatenate(starts: list[Start]) -> Start:
    """The starts of several batches, one after another."""
    regimes = (REGULAR, SINGULAR)
    lu = {
        r: (torch.cat([s.lu[r][0] for s in starts]), torch.cat([s.lu[r][1] for s in starts])) for r in regimes
    }
    return Start(
        {r: torch.cat([s.z[r] for s in starts]) for r in regimes},
        torch.cat([s.regime for s in starts]),
        lu,
        torch.cat([s.factored for s in starts]),
        torch.cat([s.fallbacks for s in starts]),
    )


@dataclass
class KKTPoint(Start):
    """Certified optima of the unit-noise program (regime 0 where none was certified), with the
    number of Jacobians each element took."""

    iterations: torch.Tensor  # (B,) int64


def _no_factors(
    batch: int, n: int, m: int, like: torch.Tensor
) -> tuple[dict[int, tuple[torch.Tensor, torch.Tensor]], torch.Tensor]:
    lu = {
        r: (
            _newton.factor_buffer(batch, robust_kkt.size(n, m, r), like),
            torch.zeros(batch, robust_kkt.size(n, m, r), dtype=torch.int32, device=like.device),
        )
        for r in (REGULAR, SINGULAR)
    }
    return lu, torch.zeros(batch, dtype=torch.bool, device=like.device)


def _cholesky_ok(matrix: torch.Tensor) -> torch.Tensor:
    return cast(torch.Tensor, torch.linalg.cholesky_ex(matrix)[1] == 0)


def _regular_residual(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """F, and whether z is where regime-1 Newton keeps its iterates: W > 0, lambda D - Xi > 0."""
    F, u, d = robust_kkt.residual_parts(z, mu, D, Q, R, REGULAR)
    return F, _cholesky_ok(u.W) & _cholesky_ok(d.set_block)


def _singular_residual(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """F, and whether z is where regime-2 Newton keeps its iterates: W > 0, lambda > 0."""
    F, u, _ = robust_kkt.residual_parts(z, mu, D, Q, R, SINGULAR)
    return F, _cholesky_ok(u.W) & (u.lam > 0)


def _covariance(z: torch.Tensor, n: int, m: int) -> torch.Tensor:
    """Xi = L W L^T of regime-1 unknowns z."""
    u = robust_kkt.unpack(z, n, m, REGULAR)
    L = torch.cat([torch.eye(n, dtype=z.dtype, device=z.device).expand(len(z), n, n), u.K], dim=-2)
    return L @ u.W @ L.mT


def _set_block(z: torch.Tensor, D: torch.Tensor, n: int, m: int) -> torch.Tensor:
    lam = robust_kkt.unpack(z, n, m, REGULAR).lam
    return lam[:, None, None] * D - _covariance(z, n, m)


def _spread(Xi: torch.Tensor, D: torch.Tensor) -> torch.Tensor:
    """lambda_max(D^-1 Xi), through D's Cholesky factor (symmetric)."""
    D_half_inverse = torch.linalg.inv(torch.linalg.cholesky(D))
    return cast(torch.Tensor, torch.linalg.eigvalsh(D_half_inverse @ Xi @ D_half_inverse.mT)[:, -1])


def _near_singular(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """lambda D - Xi close to singular, measured in D's metric (1 - lambda_max(D^-1 Xi) / lambda
    below BOUNDARY_RATIO), so that the units of the data do not matter."""
    n, m = Q.shape[-1], R.shape[-1]
    lam = robust_kkt.unpack(z, n, m, REGULAR).lam
    return 1 - _spread(_covariance(z, n, m), D) / lam < BOUNDARY_RATIO


def nominal_start(
    mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, margin: float = START_MARGIN
) -> torch.Tensor | None:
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
    c = (
        ((P * (mu @ Xi @ torch.linalg.solve(D, Xi @ mu.mT))).sum((-2, -1)) / robust_kkt.trace(P))
        .clamp_min(0)
        .sqrt()
    )
    lam = torch.maximum(c, margin * _spread(Xi, D))
    W = (1 + lam)[:, None, None] * W
    for _ in range(MAX_LAMBDA_DOUBLINGS):
        inside = _cholesky_ok(lam[:, None, None] * D - L @ W @ L.mT)
        if bool(inside.all()):
            break
        lam = torch.where(inside, lam, 2 * lam)
    return robust_kkt.pack(robust_kkt.Unknowns(K, W, P, lam))


def switch_to_singular(
    z_regular: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """Regime-2 unknowns from a regime-1 iterate near the boundary (module docstring, step 3)."""
    n, m = Q.shape[-1], R.shape[-1]
    u = robust_kkt.unpack(z_regular, n, m, REGULAR)
    _, vectors = torch.linalg.eigh(_set_block(z_regular, D, n, m))
    g = vectors[..., 0]
    v = g / (g * (D @ g[..., None])[..., 0]).sum(-1, keepdim=True).sqrt()
    x = (D @ v[..., None])[..., :n, 0]
    zeros = torch.zeros_like(x)
    start = robust_kkt.Unknowns(u.K, u.W, torch.zeros_like(u.P), u.lam, x, zeros, zeros[..., 0])
    return with_fitted_duals(robust_kkt.pack(start), mu, D, Q, R, SINGULAR)


def with_fitted_duals(
    z: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, regime: int
) -> torch.Tensor:
    """z with its dual unknowns (P; and p, tau in regime 2) replaced by the least-squares
    solution of the dual equations (S L = 0 and the gap), which are affine in them given the
    primal unknowns (K, W, lambda; x)."""
    dual_rows, dual_columns = robust_kkt.dual_indices(Q.shape[-1], R.shape[-1], regime, z.device)
    z = z.clone()
    z[:, dual_columns] = 0.0
    F, J = robust_kkt.jacobian(z, mu, D, Q, R, regime)
    A = J[:, dual_rows][:, :, dual_columns]
    z[:, dual_columns] = -(torch.linalg.pinv(A) @ F[:, dual_rows, None])[..., 0]
    return z


def start_from_solution(
    K: torch.Tensor,
    W: torch.Tensor,
    lam: torch.Tensor,
    mu: torch.Tensor,
    D: torch.Tensor,
    Q: torch.Tensor,
    R: torch.Tensor,
) -> Start:
    """A start at a solution found otherwise (the SDP's, unit noise): regime 2 where lambda D - Xi
    is near singular there, regime 1 elsewhere; duals fitted (`with_fitted_duals`)."""
    n, m = Q.shape[-1], R.shape[-1]
    z = robust_kkt.pack(robust_kkt.Unknowns(K, W, torch.zeros_like(W), lam))
    regime = torch.full((len(z),), REGULAR, dtype=torch.int64, device=z.device)
    near = _near_singular(z, mu, D, Q, R)
    starts = {REGULAR: torch.zeros_like(z), SINGULAR: z.new_zeros(len(z), robust_kkt.size(n, m, SINGULAR))}
    if bool((~near).any()):
        starts[REGULAR][~near] = with_fitted_duals(z[~near], mu[~near], D[~near], Q[~near], R[~near], REGULAR)
    if bool(near.any()):
        starts[SINGULAR][near] = switch_to_singular(z[near], mu[near], D[near], Q[near], R[near])
        regime[near] = SINGULAR
    lu, factored = _no_factors(len(z), n, m, z)
    return Start(starts, regime, lu, factored, torch.zeros_like(regime))


def restart(point: Start, start: Start, elements: torch.Tensor, earlier: Start | None) -> Start:
    """`point` with the given elements (those that fell back) restarting from `start` instead,
    their count of consecutive fallbacks one more than in the `earlier` start (if any)."""
    z = {r: point.z[r].index_put((elements,), start.z[r]) for r in (REGULAR, SINGULAR)}
    factored = point.factored.index_put((elements,), start.factored)
    fallbacks = torch.zeros_like(point.regime)
    fallbacks[elements] = 1 if earlier is None else earlier.fallbacks[elements] + 1
    return Start(z, point.regime.index_put((elements,), start.regime), point.lu, factored, fallbacks)


RESIDUALS = {REGULAR: _regular_residual, SINGULAR: _singular_residual}


def _keep_certified_starts(
    result: _newton.NewtonResult,
    certified: torch.Tensor,
    z0: torch.Tensor,
    theta: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    regime: int,
) -> None:
    """Where Newton ended uncertified but started at a point the certificate accepts (a warm
    start at the optimum of the same problem), the start, with the factors of the Jacobian there
    (for the backward pass); `result` and `certified` updated in place. Newton's last step is
    taken at its convergence test, and on badly conditioned problems it can leave an optimum:
    an expert's Q and R six decades apart made a fit's warm start at its own certified optimum
    end uncertified, and the SDP then wrongly called the problem infeasible."""
    rows = torch.nonzero(~certified)[:, 0]
    mu, D, Q, R = (t[rows] for t in theta)
    at_start = robust_kkt.certify(z0[rows], mu, D, Q, R, regime)
    if not bool(at_start.any()):
        return
    rows = rows[at_start]
    mu, D, Q, R = (t[rows] for t in theta)
    _, J = robust_kkt.jacobian(z0[rows], mu, D, Q, R, regime=regime)
    lu, pivots, info = torch.linalg.lu_factor_ex(J)
    factored = info == 0
    rows, lu, pivots = rows[factored], lu[factored], pivots[factored]
    result.z[rows], result.lu[rows], result.pivots[rows] = z0[rows], lu, pivots
    result.factored[rows] = True
    certified[rows] = True


def solve(
    mu: torch.Tensor,
    D: torch.Tensor,
    Q: torch.Tensor,
    R: torch.Tensor,
    warm: Start | None = None,
    compiled: bool | None = None,
) -> KKTPoint:
    """Certified optima where the attempts of the module docstring find them. `compiled`: Newton
    by the compiled kernel (`_kernel_newton`) or by torch (`_newton`); by default the kernel
    where it runs (CPU, float64)."""
    batch, n, m = len(mu), Q.shape[-1], R.shape[-1]
    if compiled is None:
        compiled = mu.device.type == "cpu" and mu.dtype == torch.float64
    theta = (mu, D, Q, R)
    lu, factored = _no_factors(batch, n, m, mu)
    point = KKTPoint(
        z={r: mu.new_zeros(batch, robust_kkt.size(n, m, r)) for r in (REGULAR, SINGULAR)},
        regime=torch.zeros(batch, dtype=torch.int64, device=mu.device),
        lu=lu,
        factored=factored,
        fallbacks=torch.zeros(batch, dtype=torch.int64, device=mu.device),
        iterations=torch.zeros(batch, dtype=torch.int64, device=mu.device),
    )

    def attempt(
        regime: int,
        elements: torch.Tensor,
        z0: torch.Tensor,
        budget: dict[int, int],
        factors: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ) -> None:
        """Newton in one regime; regime-1 elements that stop at the boundary go on in regime 2."""
        th = cast(
            tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], tuple(t[elements] for t in theta)
        )
        if compiled:
            result, certified = _kernel_newton.solve(
                regime,
                z0,
                th,
                tolerance=NEWTON_TOLERANCE,
                max_iterations=budget[regime],
                boundary_ratio=BOUNDARY_RATIO if regime == REGULAR else None,
                factors=factors,
            )
        else:
            result = _newton.solve(
                RESIDUALS[regime],
                functools.partial(robust_kkt.jacobian, regime=regime),
                z0,
                th,
                tolerance=NEWTON_TOLERANCE,
                max_iterations=budget[regime],
                stop_at_boundary=_near_singular if regime == REGULAR else None,
                factors=factors,
            )
            certified = result.factored & robust_kkt.certify(result.z, *th, regime)
        point.iterations[elements] += result.iterations
        if not bool(certified.all()):
            _keep_certified_starts(result, certified, z0, th, regime)
        kept = elements[certified]
        point.z[regime][kept] = result.z[certified]
        point.lu[regime][0][kept] = result.lu[certified]
        point.lu[regime][1][kept] = result.pivots[certified]
        point.factored[kept] = True
        point.regime[kept] = regime
        if regime == REGULAR:
            near = ~certified & _near_singular(result.z, *th)
            if bool(near.any()):
                switched = switch_to_singular(result.z[near], *(t[near] for t in th))
                attempt(SINGULAR, elements[near], switched, budget)

    z0: torch.Tensor | None  # a warm start's unknowns, then the nominal start (None if there is none)
    cold = torch.ones(batch, dtype=torch.bool, device=mu.device)
    if warm is not None:
        cold &= (warm.fallbacks < SDP_STREAK) | (warm.fallbacks % PROBE_PERIOD == 0)
        warm = Start(warm.z, torch.where(cold, warm.regime, 0), warm.lu, warm.factored, warm.fallbacks)
        warm_budget = {regime: min(WARM_ITERATIONS, limit) for regime, limit in MAX_ITERATIONS.items()}
        for regime in (REGULAR, SINGULAR):
            elements = torch.nonzero(warm.regime == regime)[:, 0]
            if len(elements):
                z0 = warm.z[regime][elements]
                inside = RESIDUALS[regime](z0, *(t[elements] for t in theta))[1]
                if bool(inside.any()):
                    kept = elements[inside]
                    factors = (warm.lu[regime][0][kept], warm.lu[regime][1][kept], warm.factored[kept])
                    attempt(regime, kept, z0[inside], warm_budget, factors)
                    cold[elements[inside]] = False

    unsolved = torch.nonzero(cold & (point.regime == 0))[:, 0]
    if len(unsolved):
        z0 = nominal_start(*(t[unsolved] for t in theta))  # type: ignore[arg-type]  # four tensors, not margin
        if z0 is not None:
            attempt(REGULAR, unsolved, z0, MAX_ITERATIONS)
    return point
