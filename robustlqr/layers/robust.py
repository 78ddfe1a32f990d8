"""The LMI-Robust-LQR layer: the paper's robust program (with the erratum's - lambda I term), solved
exactly by Newton on its optimality conditions, with the SDP as reference and fallback.

Two methods, one answer:

- `method="kkt"` (default): batched Newton on the program's reduced KKT system (`robust_kkt`,
  both regimes; starts and regime switch in `_robust_newton`). Every element returned passes the
  certificate of `robust_kkt.certify`, a proof of global optimality; an element that does not
  is solved by the SDP path instead, and the solution says which (`fell_back`). Backward: the
  implicit function theorem on the same system (`implicit.root_vjp`), reusing the LU factors of
  its Jacobian from the forward pass (one solve with the transpose, then one vector-Jacobian
  product of the residual); the bound's gradient needs no solve at all (envelope theorem,
  `robust_kkt.cost_gradients`).
- `method="sdp"`: the SDP through cvxpylayers and Clarabel (`sdp.robust_sdp`), checked.

Where the optimum changes regime (lambda D - Xi becomes singular) the solution is continuous but
not differentiable; on either side the gradients are exact.

sigma is factored out exactly: Xi and lambda scale with sigma^2 and K does not depend on sigma,
so the program is solved for sigma = 1 and Xi, lambda and the cost are scaled after
(dK/dsigma = 0; a sigma^2 that overflows the scaled outputs raises NonFiniteError).
"""

import dataclasses
import functools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, cast

import torch

from robustlqr import _checks
from robustlqr._checks import ArrayLike
from robustlqr.errors import ArgumentError, NonFiniteError, ShapeError
from robustlqr.implicit import lu_adjoint, root_vjp
from robustlqr.layers import _robust_newton, robust_kkt
from robustlqr.layers.sdp import robust_sdp

METHODS = ("kkt", "sdp")
SOLVED_BY_SDP = 0
"""`RobustLQRSolution.regime` of an element the SDP solved (its regime is not determined)."""


@dataclass(frozen=True)
class RobustLQRSolution:
    """LMI-Robust-LQR solution, u = K x.

    K (..., m, n); W (..., n, n) the worst-case stationary state covariance bound; Xi
    (..., n+m, n+m) = [[W, W K^T], [K W, K W K^T]]; lam (...) the S-lemma multiplier;
    cost (...) = trace(blkdiag(Q, R) Xi), the bound on the stationary average cost per step
    that holds for every [A, B] in the uncertainty set.

    regime (...): 1 where lambda D - Xi > 0 at the optimum, 2 where it is singular, 0 where the
    SDP solved the element; fell_back (...): True where Newton's answer was not certified and
    the SDP solved it instead. iterations (...): Newton's Jacobians per element (0 with
    method="sdp"). restart: where Newton starts when this solution is passed as `warm_start`
    (certified optima, and the SDP's solutions where it was used).
    """

    K: torch.Tensor
    W: torch.Tensor
    Xi: torch.Tensor
    lam: torch.Tensor
    cost: torch.Tensor
    regime: torch.Tensor
    fell_back: torch.Tensor
    iterations: torch.Tensor
    restart: _robust_newton.Start | None = None

    def part(self, index: int) -> "RobustLQRSolution":
        """Element `index` of a solution with one batch dimension, as if it had been solved alone
        (batch shape ()): a warm start for that problem by itself."""
        if self.regime.ndim != 1:
            raise ShapeError(f"part: a solution with one batch dimension, not {tuple(self.regime.shape)}")
        fields = {name: getattr(self, name)[index] for name in _TENSOR_FIELDS}
        restart = None if self.restart is None else self.restart.select(torch.tensor([index]))
        return RobustLQRSolution(**fields, restart=restart)

    def select(self, indices: Sequence[int]) -> "RobustLQRSolution":
        """The given elements of a solution with one batch dimension, in their order."""
        if self.regime.ndim != 1:
            raise ShapeError(f"select: a solution with one batch dimension, not {tuple(self.regime.shape)}")
        rows = torch.tensor(list(indices), dtype=torch.int64)
        fields = {name: getattr(self, name)[rows] for name in _TENSOR_FIELDS}
        return RobustLQRSolution(
            **fields, restart=None if self.restart is None else self.restart.select(rows)
        )

    @staticmethod
    def concatenate(
        pieces: "Sequence[RobustLQRSolution | None]", sizes: Sequence[int]
    ) -> "RobustLQRSolution | None":
        """Solutions with one batch dimension, of `sizes` elements each, one after another: the
        warm start of all their problems solved together. A None piece (no previous solution)
        starts cold; all None (or a piece solved by method="sdp", which has no start), None."""
        present = [p for p in pieces if p is not None]
        if not present or any(p.restart is None for p in present):
            return None
        template = present[0]
        if any(p.regime.ndim != 1 for p in present):
            raise ShapeError("concatenate: solutions with one batch dimension")
        m, n = template.K.shape[-2:]

        def filled(piece: "RobustLQRSolution | None", size: int) -> "RobustLQRSolution":
            if piece is not None:
                return piece
            zeros = {
                name: getattr(template, name).new_zeros(size, *getattr(template, name).shape[1:])
                for name in _TENSOR_FIELDS
            }
            return RobustLQRSolution(**zeros, restart=_robust_newton.cold_start(size, n, m, template.K))

        whole = [filled(piece, size) for piece, size in zip(pieces, sizes, strict=True)]
        fields = {name: torch.cat([getattr(p, name) for p in whole]) for name in _TENSOR_FIELDS}
        restarts = [cast(_robust_newton.Start, p.restart) for p in whole]
        return RobustLQRSolution(**fields, restart=_robust_newton.concatenate(restarts))

    @staticmethod
    def stack(parts: "Sequence[RobustLQRSolution | None]") -> "RobustLQRSolution | None":
        """Solutions of batch shape () (`part`s) stacked on a new batch dimension: `concatenate`
        of them as pieces of one element each."""
        if any(p is not None and p.regime.ndim != 0 for p in parts):
            raise ShapeError("stack: solutions of batch shape () (one problem each)")
        pieces = [
            None
            if p is None
            else dataclasses.replace(p, **{name: getattr(p, name)[None] for name in _TENSOR_FIELDS})
            for p in parts
        ]
        return RobustLQRSolution.concatenate(pieces, [1] * len(parts))


_TENSOR_FIELDS = ("K", "W", "Xi", "lam", "cost", "regime", "fell_back", "iterations")


class _CertifiedOptimum(torch.autograd.Function):
    """(K, W, lambda, cost) at a certified optimum z of the unit-noise program, differentiable in
    (mu, D, Q, R): the bound by the envelope theorem (`robust_kkt.cost_gradients`), K, W and
    lambda by the implicit function theorem on robust_kkt.residual(z, mu, D, Q, R) == 0
    (`implicit.root_vjp`, its adjoint solved with the LU factors of the forward pass's last
    Jacobian). Elements without a certificate (regime 0) give zeros and no gradient."""

    @staticmethod
    def forward(
        ctx: Any,
        point: _robust_newton.KKTPoint,
        mu: torch.Tensor,
        D: torch.Tensor,
        Q: torch.Tensor,
        R: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        n, m = Q.shape[-1], R.shape[-1]
        K, W = mu.new_zeros(len(mu), m, n), mu.new_zeros(len(mu), n, n)
        lam, cost = mu.new_zeros(len(mu)), mu.new_zeros(len(mu))
        for regime, elements in _elements_by_regime(point):
            u = robust_kkt.unpack(point.z[regime][elements], n, m, regime)
            K[elements], W[elements], lam[elements] = u.K, u.W, u.lam
            cost[elements] = robust_kkt.trace(u.P)  # trace(P) = trace(Qb Xi) at the optimum
        ctx.point = point
        ctx.save_for_backward(mu, D, Q, R)
        return K, W, lam, cost

    @staticmethod
    def backward(
        ctx: Any, K_bar: torch.Tensor, W_bar: torch.Tensor, lam_bar: torch.Tensor, cost_bar: torch.Tensor
    ) -> tuple[torch.Tensor | None, ...]:
        if torch.is_grad_enabled():
            raise NotImplementedError("the robust layer gives first derivatives only")
        point = ctx.point
        problems = ctx.saved_tensors  # mu, D, Q, R
        grads = [torch.zeros_like(t) for t in problems]
        for regime, elements in _elements_by_regime(point):
            mu, D, Q, R = theta = tuple(t[elements] for t in problems)
            z = point.z[regime][elements]
            envelope = robust_kkt.cost_gradients(z, mu, D, Q, R, regime)
            for grad, part in zip(grads, envelope, strict=True):
                grad[elements] += cost_bar[elements, None, None] * part
            z_bar = robust_kkt.pack_cotangent(K_bar[elements], W_bar[elements], lam_bar[elements], regime)
            if not bool(z_bar.any()):
                continue
            lu, pivots = (factor[elements] for factor in point.lu[regime])
            optimality = functools.partial(robust_kkt.residual, regime=regime)
            implicit = root_vjp(optimality, z, theta, z_bar, lu_adjoint(lu, pivots), ctx.needs_input_grad[1:])
            for grad, theta_bar in zip(grads, implicit, strict=True):
                if theta_bar is not None:
                    grad[elements] += theta_bar
        mu_bar, D_bar, Q_bar, R_bar = grads
        return None, mu_bar, _symmetric(D_bar), _symmetric(Q_bar), _symmetric(R_bar)


def _elements_by_regime(point: _robust_newton.KKTPoint) -> Iterator[tuple[int, torch.Tensor]]:
    for regime in (robust_kkt.REGULAR, robust_kkt.SINGULAR):
        elements = torch.nonzero(point.regime == regime)[:, 0]
        if len(elements):
            yield regime, elements


def _symmetric(M: torch.Tensor) -> torch.Tensor:
    return (M + M.mT) / 2


def _flat(tensor: torch.Tensor, batch: torch.Size, core: int) -> torch.Tensor:
    """Broadcast to the batch and flatten the batch into one dimension."""
    shape = tensor.shape[tensor.ndim - core :]
    return tensor.expand(*batch, *shape).reshape(-1, *shape)


def _positions(batch: torch.Size, flat_indices: torch.Tensor) -> Callable[[int], str]:
    """positions(i) for `robust_sdp`: where element i of a subset sits in the caller's batch."""
    return lambda i: _checks.at_flat_index(int(flat_indices[i]), tuple(batch))


def robust_lqr(
    A_bar: ArrayLike,
    B_bar: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    D: ArrayLike,
    sigma: ArrayLike,
    method: str = "kkt",
    warm_start: RobustLQRSolution | None = None,
) -> RobustLQRSolution:
    """The LMI-Robust-LQR layer for the set {[A, B] : (X^T - mu^T)^T D (X^T - mu^T) <= I}.

    A_bar (..., n, n), B_bar (..., n, m), Q (..., n, n) > 0, R (..., m, m) > 0,
    D (..., n+m, n+m) > 0, sigma (...) > 0, broadcast over leading batch dimensions and
    differentiable in all of them. `method`: "kkt" (default) or "sdp" (module docstring).
    `warm_start`: a previous solution of the same batch shape (e.g. last training iteration's);
    Newton starts there, where it is still admissible.
    """
    if method not in METHODS:
        raise ArgumentError(f"method must be one of {METHODS}, got {method!r}", "method")
    A_bar, B_bar, n, m = _checks.system(A_bar, B_bar)
    Q = _checks.positive_definite("Q", Q, n)
    R = _checks.positive_definite("R", R, m)
    D = _checks.positive_definite("D", D, n + m)
    sigma = _checks.positive_scalar("sigma", sigma)
    batch = _checks.batch_shape(
        A_bar=(A_bar, 2), B_bar=(B_bar, 2), Q=(Q, 2), R=(R, 2), D=(D, 2), sigma=(sigma, 0)
    )
    mu = _flat(torch.cat([A_bar.expand(*batch, n, n), B_bar.expand(*batch, n, m)], dim=-1), batch, 2)
    D, Q, R = _flat(D, batch, 2), _flat(Q, batch, 2), _flat(R, batch, 2)
    size = len(mu)
    restart: _robust_newton.Start | None
    if method == "sdp":
        K, W, Xi, lam, cost = robust_sdp(mu, D, Q, R, _positions(batch, torch.arange(size)))
        regime = torch.full((size,), SOLVED_BY_SDP, dtype=torch.int64, device=mu.device)
        fell_back = torch.zeros(size, dtype=torch.bool, device=mu.device)
        iterations, restart = torch.zeros(size, dtype=torch.int64, device=mu.device), None
    else:
        warm = _warm_point(warm_start, batch)
        with torch.no_grad():
            point = _robust_newton.solve(mu.detach(), D.detach(), Q.detach(), R.detach(), warm)
        K, W, lam, cost = cast(
            tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
            _CertifiedOptimum.apply(point, mu, D, Q, R),  # type: ignore[no-untyped-call]
        )
        eye = torch.eye(n, dtype=mu.dtype, device=mu.device).expand(size, n, n)
        L = torch.cat([eye, K], dim=-2)
        Xi = L @ W @ L.mT
        regime, iterations, restart = point.regime.clone(), point.iterations, point
        fell_back = regime == SOLVED_BY_SDP
        if bool(fell_back.any()):
            rest = torch.nonzero(fell_back)[:, 0]
            theta = (mu[rest], D[rest], Q[rest], R[rest])
            solved = robust_sdp(*theta, _positions(batch, rest))
            K, W, Xi, lam, cost = (
                t.index_put((rest,), s) for t, s in zip((K, W, Xi, lam, cost), solved, strict=True)
            )
            with torch.no_grad():
                start = _robust_newton.start_from_solution(
                    K[rest], W[rest], lam[rest], *(t.detach() for t in theta)
                )
            restart = _robust_newton.restart(point, start, rest, warm)

    sigma2 = (sigma**2).expand(batch).reshape(-1)
    Xi = sigma2[:, None, None] * Xi
    lam = sigma2 * lam
    cost = sigma2 * cost
    W = sigma2[:, None, None] * W
    if not (bool(torch.isfinite(Xi).all()) and bool(torch.isfinite(cost).all())):
        raise NonFiniteError("sigma^2 times the robust solution overflows or underflows: rescale sigma")
    return RobustLQRSolution(
        K=K.reshape(*batch, m, n),
        W=W.reshape(*batch, n, n),
        Xi=Xi.reshape(*batch, n + m, n + m),
        lam=lam.reshape(batch),
        cost=cost.reshape(batch),
        regime=regime.reshape(batch),
        fell_back=fell_back.reshape(batch),
        iterations=iterations.reshape(batch),
        restart=restart,
    )


def _warm_point(warm_start: RobustLQRSolution | None, batch: torch.Size) -> _robust_newton.Start | None:
    if warm_start is None or warm_start.restart is None:
        return None
    if tuple(warm_start.regime.shape) != tuple(batch):
        raise ShapeError(
            f"warm_start has batch shape {tuple(warm_start.regime.shape)}, the problem {tuple(batch)}"
        )
    return warm_start.restart
