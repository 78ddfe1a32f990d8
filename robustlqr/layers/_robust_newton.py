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

4. Where no attempt certified a cold element, steps 2 and 3 again from starts with other margins
   (RETRY_MARGINS: 1, 2, 10, 20), each for the elements still uncertified. Which margin works
   for a problem near the edge of feasibility is not predictable, and with the compiled Newton
   (`_kernel_newton`) an attempt costs about a millisecond for a few elements, less than the
   SDP takes for them. Measured on three paper-setting batches of 128: the retries certified
   7 of the 12 elements the first attempt left (margins 50 and more certified none).

Elements no attempt certifies within the iteration budgets are left to the caller (the SDP
fallback).
"""

import functools
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch

from robustlqr.errors import RobustLQRError
from robustlqr.implicit import stein_doubling
from robustlqr.layers import (
    _blas_threads,
    _kernel_cache,
    _kernel_fixed_gain,
    _kernel_newton,
    _newton,
    robust_kkt,
)
from robustlqr.layers.dare import dare_lqr
from robustlqr.layers.robust_kkt import REGULAR, SINGULAR

NEWTON_TOLERANCE = 1e-11
MAX_ITERATIONS = {REGULAR: 15, SINGULAR: 10}
WARM_ITERATIONS = 5
BOUNDARY_RATIO = 1e-2
MAX_LAMBDA_DOUBLINGS = 60
START_MARGIN = 5.0
RETRY_MARGINS = (1.0, 2.0, 10.0, 20.0)
"""Margins of the cold attempts after the first, for the elements no earlier one certified."""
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


@dataclass
class NominalStart:
    """What the nominal starts of the module docstring (step 2) share whatever their margin, per
    element: the nominal LQR gain K and cost-to-go P, the nominal closed loop's stationary
    covariance W under unit noise, the scale c at which the gap's terms balance, and
    lambda_max(D^-1 Xi) (`spread`)."""

    K: torch.Tensor
    P: torch.Tensor
    W: torch.Tensor
    c: torch.Tensor
    spread: torch.Tensor


def nominal_parts(mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor) -> NominalStart | None:
    """The nominal start's parts; None where the nominal LQR problem itself cannot be solved
    (the caller falls back)."""
    n = Q.shape[-1]
    A, B = mu[..., :n], mu[..., n:]
    try:
        nominal = dare_lqr(A, B, Q, R)
    except RobustLQRError:
        return None
    K, P = nominal.K, nominal.P
    eye = torch.eye(n, dtype=mu.dtype, device=mu.device).expand_as(P)
    W, converged = stein_doubling(A + B @ K, eye.clone())
    if not bool(converged.all()):
        return None
    L = torch.cat([eye, K], dim=-2)
    Xi = L @ W @ L.mT
    c = (
        ((P * (mu @ Xi @ torch.linalg.solve(D, Xi @ mu.mT))).sum((-2, -1)) / robust_kkt.trace(P))
        .clamp_min(0)
        .sqrt()
    )
    return NominalStart(K, P, W, c, _spread(Xi, D))


def start_at_margin(parts: NominalStart, D: torch.Tensor, margin: float) -> torch.Tensor:
    """Regime-1 unknowns of the nominal start with the given margin (module docstring, step 2)."""
    n = parts.K.shape[-1]
    lam = torch.maximum(parts.c, margin * parts.spread)
    W = (1 + lam)[:, None, None] * parts.W
    eye = torch.eye(n, dtype=D.dtype, device=D.device).expand_as(W)
    L = torch.cat([eye, parts.K], dim=-2)
    Xi = L @ W @ L.mT
    for _ in range(MAX_LAMBDA_DOUBLINGS):
        inside = _cholesky_ok(lam[:, None, None] * D - Xi)
        if bool(inside.all()):
            break
        lam = torch.where(inside, lam, 2 * lam)
    return robust_kkt.pack(robust_kkt.Unknowns(parts.K, W, parts.P, lam))


def switch_to_singular(
    z_regular: torch.Tensor, mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """Regime-2 unknowns from a regime-1 iterate near the boundary (module docstring, step 3)."""
    n, m = Q.shape[-1], R.shape[-1]
    u = robust_kkt.unpack(z_regular, n, m, REGULAR)
    _, vectors = torch.linalg.eigh(_set_block(z_regular, D, n, m))
    g = vectors[..., 0]
    # The eigenvector's sign is LAPACK's choice, and (x, p) follow it: fixed here (the largest
    # entry positive) so that both paths, torch and compiled, take the same start.
    g = g * torch.sign(g.gather(-1, g.abs().argmax(-1, keepdim=True)))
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
    """Certified optima where the attempts of the module docstring find them. `compiled`: the
    attempts by the compiled kernel (`_kernel_newton`) or by torch (`_newton`, the reference);
    by default the kernel where it runs (CPU, float64)."""
    batch, n, m = len(mu), Q.shape[-1], R.shape[-1]
    if compiled is None:
        compiled = _kernel_cache.COMPILED and mu.device.type == "cpu" and mu.dtype == torch.float64
    lu, factored = _no_factors(batch, n, m, mu)
    point = KKTPoint(
        z={r: mu.new_zeros(batch, robust_kkt.size(n, m, r)) for r in (REGULAR, SINGULAR)},
        regime=torch.zeros(batch, dtype=torch.int64, device=mu.device),
        lu=lu,
        factored=factored,
        fallbacks=torch.zeros(batch, dtype=torch.int64, device=mu.device),
        iterations=torch.zeros(batch, dtype=torch.int64, device=mu.device),
    )
    theta = (mu, D, Q, R)
    if compiled:
        compile_kernels()
    attempts = _CompiledAttempts(point, theta) if compiled else _TorchAttempts(point, theta)
    cold = torch.ones(batch, dtype=torch.bool, device=mu.device)
    if warm is not None:
        cold &= (warm.fallbacks < SDP_STREAK) | (warm.fallbacks % PROBE_PERIOD == 0)
        warm = Start(warm.z, torch.where(cold, warm.regime, 0), warm.lu, warm.factored, warm.fallbacks)
        cold &= ~attempts.warm(warm)
    unsolved = torch.nonzero(cold & (point.regime == 0))[:, 0]
    if len(unsolved):
        parts = nominal_parts(*(t[unsolved] for t in theta))
        if parts is not None:
            attempts.cold(unsolved, parts)
    point.factored = point.regime != 0
    return point


WARM_BUDGET = {regime: min(WARM_ITERATIONS, limit) for regime, limit in MAX_ITERATIONS.items()}


class _TorchAttempts:
    """The attempts of the module docstring on a batch, by torch (`_newton`), into `point`."""

    def __init__(self, point: KKTPoint, theta: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]):
        self.point, self.theta = point, theta

    def warm(self, warm: Start) -> torch.Tensor:
        """The warm attempts; which elements were tried (a usable start in its regime)."""
        tried = torch.zeros_like(warm.factored)
        for regime in (REGULAR, SINGULAR):
            elements = torch.nonzero(warm.regime == regime)[:, 0]
            if len(elements):
                z0 = warm.z[regime][elements]
                inside = RESIDUALS[regime](z0, *(t[elements] for t in self.theta))[1]
                if bool(inside.any()):
                    kept = elements[inside]
                    factors = (warm.lu[regime][0][kept], warm.lu[regime][1][kept], warm.factored[kept])
                    self._attempt(regime, kept, z0[inside], WARM_BUDGET, factors)
                    tried[kept] = True
        return tried

    def cold(self, elements: torch.Tensor, parts: NominalStart) -> None:
        """The cold attempts of the given elements, one margin after another."""
        rows = torch.arange(len(elements), device=elements.device)
        for margin in (START_MARGIN, *RETRY_MARGINS):
            z0 = start_at_margin(_select(parts, rows), self.theta[1][elements], margin)
            self._attempt(REGULAR, elements, z0, MAX_ITERATIONS)
            unsolved = self.point.regime[elements] == 0
            elements, rows = elements[unsolved], rows[unsolved]
            if not len(elements):
                break

    def _attempt(
        self,
        regime: int,
        elements: torch.Tensor,
        z0: torch.Tensor,
        budget: dict[int, int],
        factors: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ) -> None:
        """Newton in one regime; regime-1 elements that stop at the boundary go on in regime 2."""
        point = self.point
        th = cast(
            tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
            tuple(t[elements] for t in self.theta),
        )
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
        point.regime[kept] = regime
        if regime == REGULAR:
            near = ~certified & _near_singular(result.z, *th)
            if bool(near.any()):
                switched = switch_to_singular(result.z[near], *(t[near] for t in th))
                self._attempt(SINGULAR, elements[near], switched, budget)


class _CompiledAttempts:
    """The same attempts by the compiled kernel (`_kernel_newton`), writing into `point`'s
    memory (numpy views of its tensors)."""

    def __init__(self, point: KKTPoint, theta: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]):
        self.point = point
        self.theta = tuple(t.detach().contiguous().numpy() for t in theta)
        # lu buffers are laid out as torch's factors (column-major): their transposes are C order.
        self.out = (
            point.z[REGULAR].numpy(),
            point.z[SINGULAR].numpy(),
            point.lu[REGULAR][0].mT.numpy(),
            point.lu[REGULAR][1].numpy(),
            point.lu[SINGULAR][0].mT.numpy(),
            point.lu[SINGULAR][1].numpy(),
        )

    def _common(self, budget: dict[int, int]) -> tuple[object, ...]:
        return (
            *self.theta,
            NEWTON_TOLERANCE,
            (budget[REGULAR], budget[SINGULAR]),
            BOUNDARY_RATIO,
            self.out,
            self.point.regime.numpy(),
            self.point.iterations.numpy(),
        )

    def warm(self, warm: Start) -> torch.Tensor:
        for regime in (REGULAR, SINGULAR):
            rows = warm.factored & (warm.regime == regime)
            self.point.lu[regime][0][rows] = warm.lu[regime][0][rows]
            self.point.lu[regime][1][rows] = warm.lu[regime][1][rows]
        with _blas_threads.single_threaded():
            tried = _kernel_newton.solve_warm(
                warm.regime.numpy(),
                warm.z[REGULAR].contiguous().numpy(),
                warm.z[SINGULAR].contiguous().numpy(),
                warm.factored.numpy(),
                *self._common(WARM_BUDGET),
            )
        return torch.from_numpy(tried)

    def cold(self, elements: torch.Tensor, parts: NominalStart) -> None:
        with _blas_threads.single_threaded():
            _kernel_newton.solve_cold(
                elements.numpy(),
                *(t.contiguous().numpy() for t in (parts.K, parts.P, parts.W, parts.c, parts.spread)),
                np.array((START_MARGIN, *RETRY_MARGINS)),
                MAX_LAMBDA_DOUBLINGS,
                *self._common(MAX_ITERATIONS),
            )


def _select(parts: NominalStart, rows: torch.Tensor) -> NominalStart:
    return NominalStart(*(t[rows] for t in (parts.K, parts.P, parts.W, parts.c, parts.spread)))


_KERNELS_READY = threading.Event()  # this process's kernels compiled or loaded
_KERNELS_LOCK = threading.Lock()  # one thread of the process compiles them


def compile_kernels(progress: Callable[[str], None] | None = None) -> None:
    """Compile the kernels (`_kernel_newton`, `_kernel_fixed_gain`), or load them from numba's
    on-disk cache (`_kernel_cache`), once per process: compiling takes about 4 minutes on a
    2-core machine, once per install (setup starts it in the background; a worker's start waits
    for it, `progress` told every 10 s); loading takes about a second. The layers call it before
    their first kernel call, so that no process compiles beside another. Nothing to do without
    numba's JIT."""
    if _KERNELS_READY.is_set() or not _kernel_cache.COMPILED:
        return
    with _KERNELS_LOCK, _kernel_cache.compiling(_kernel_newton.solve_cold, progress):
        if _KERNELS_READY.is_set():
            return
        mu = torch.tensor([[[0.5, 1.0]]], dtype=torch.float64)
        eye = torch.eye(1, dtype=torch.float64)[None]
        theta = (mu, torch.eye(2, dtype=torch.float64)[None], eye, eye)
        _KERNELS_READY.set()  # the calls below are the first (`solve` would come back here)
        try:
            solve(*theta, warm=solve(*theta, compiled=True), compiled=True)
            _kernel_fixed_gain.bounds(mu[:, :, 1:].numpy().copy(), *(t.numpy() for t in theta))
        except BaseException:
            _KERNELS_READY.clear()
            raise
