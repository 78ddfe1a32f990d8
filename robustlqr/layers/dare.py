"""Exact infinite-horizon LQR: the discrete algebraic Riccati equation (DARE).

Forward: a batched structured doubling algorithm (SDA; Chu, Fan & Lin 2005) for the
stabilising solution P of

    P = Ric(P) = A^T P A + Q - A^T P B (R + B^T P B)^{-1} B^T P A,

which converges quadratically when (A, B) is stabilisable and Q > 0.
Backward: implicit differentiation of that fixed point (`robustlqr.implicit`): at the solution,
dRic/dP [dP] = A_cl^T dP A_cl with A_cl = A + B K, so the adjoint is one Stein equation in A_cl
(an adjoint Lyapunov equation), never an unrolled iteration.
"""

import math
from dataclasses import dataclass
from typing import cast

import torch

from robustlqr import _checks
from robustlqr._checks import ArrayLike
from robustlqr.errors import InaccurateSolutionError, NotStabilizableError
from robustlqr.implicit import fixed_point, stein_doubling

MAX_SDA_STEPS = 100
SDA_CONVERGED = 1e-8
RESIDUAL_TOLERANCE = 1e-9
NEWTON_STEPS = 3
STABILITY_MARGIN = 1e-9


@dataclass(frozen=True)
class LQRSolution:
    """Infinite-horizon LQR solution, u = K x.

    K: (..., m, n) gain; P: (..., n, n) cost-to-go matrix; cost: (...) stationary average
    cost per step under noise N(0, sigma^2 I), sigma^2 trace(P).
    """

    K: torch.Tensor
    P: torch.Tensor
    cost: torch.Tensor


def lqr_gain(P: torch.Tensor, A: torch.Tensor, B: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """K = -(R + B^T P B)^{-1} B^T P A, the gain that is optimal for cost-to-go P."""
    return -cast(torch.Tensor, torch.linalg.solve(R + B.mT @ P @ B, B.mT @ P @ A))


def riccati_map(
    P: torch.Tensor, A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """Ric(P); the DARE's solution satisfies riccati_map(P, A, B, Q, R) == P."""
    K = lqr_gain(P, A, B, R)
    return A.mT @ P @ A + Q + A.mT @ P @ B @ K


def dare_residual(
    P: torch.Tensor, A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """Relative residual |Ric(P) - P|_max / |P|_max per batch element."""
    residual = (riccati_map(P, A, B, Q, R) - P).abs().amax(dim=(-2, -1))
    return residual / P.abs().amax(dim=(-2, -1))


def closed_loop(
    P: torch.Tensor, A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """A + B K(P). (Q is unused; the signature is the fixed point's: contraction(X, *theta).)"""
    return A + B @ lqr_gain(P, A, B, R)


def _structured_doubling(
    A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(H_k, A_k) after convergence or the step limit: H_k -> P, and A_k -> 0 (as the closed
    loop's spectral radius to the power 2^k) exactly when P is stabilising. H's next increment
    is A_k^T H_k (I + G_k H_k)^{-1} A_k, so once |A_k| <= SDA_CONVERGED it is below machine
    precision relative to H, and that element stops: each element of a batch takes the steps
    it would take alone (so a batch's answers are its elements' own)."""
    n = A.shape[-1]
    eye = torch.eye(n, dtype=A.dtype).expand_as(A)
    A_k = A.clone()
    G_k = B @ torch.linalg.solve(R, B.mT)
    H_k = Q.clone()
    for _ in range(MAX_SDA_STEPS):
        # An element that overflowed stops too (NaN compares False); the caller's checks then
        # reject its P.
        largest = A_k.abs().amax(dim=(-2, -1))
        going = (largest > SDA_CONVERGED) & (largest < math.inf)
        if not bool(going.any()):
            break
        # solve_ex: no per-step sync on singularity; a failure shows up as non-finite H.
        W_inv_AG = torch.linalg.solve_ex(eye + G_k @ H_k, torch.cat([A_k, G_k], dim=-1))[0]
        W_inv_A, W_inv_G = W_inv_AG[..., :n], W_inv_AG[..., n:]
        step = going[..., None, None]
        H_k = torch.where(step, H_k + A_k.mT @ H_k @ W_inv_A, H_k)
        G_k = torch.where(step, G_k + A_k @ W_inv_G @ A_k.mT, G_k)
        A_k = torch.where(step, A_k @ W_inv_A, A_k)
    return (H_k + H_k.mT) / 2, A_k


def is_stabilisable(A: torch.Tensor, B: torch.Tensor) -> bool:
    """PBH test for one system: rank [A - lambda I, B] = n for every |lambda| >= 1."""
    n = A.shape[-1]
    AB = torch.cat([A, B], dim=-1).to(torch.complex128)
    scale = max(float(AB.abs().max()), 1.0)
    for eigenvalue in torch.linalg.eigvals(A):
        if eigenvalue.abs() < 1 - STABILITY_MARGIN:
            continue
        pencil = AB.clone()
        pencil[:, :n] -= eigenvalue * torch.eye(n, dtype=torch.complex128)
        if torch.linalg.svdvals(pencil)[-1] <= 1e-10 * scale:
            return False
    return True


def _newton_step(
    P: torch.Tensor, A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> torch.Tensor:
    """One Newton (Hewer / Kleinman) step: the cost-to-go of P's own gain, a Stein solve."""
    K = lqr_gain(P, A, B, R)
    F = A + B @ K
    P_next, _ = stein_doubling(F.mT, Q + K.mT @ R @ K)
    return (P_next + P_next.mT) / 2


def _solve_dare(A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """The stabilising DARE solution, checked: finite, small residual, stable closed loop.
    Where doubling leaves a residual above tolerance (cheap control, R << Q, loses digits in
    (R + B^T P B)^{-1}), up to NEWTON_STEPS Newton steps refine it."""
    P, A_k = _structured_doubling(A, B, Q, R)
    finite = torch.isfinite(P).all(dim=-1).all(dim=-1) & torch.isfinite(A_k).all(dim=-1).all(dim=-1)
    P = torch.where(finite[..., None, None], P, Q)
    stabilising = finite & (A_k.abs().amax(dim=(-2, -1)) <= SDA_CONVERGED)
    residual = dare_residual(P, A, B, Q, R)
    for _ in range(NEWTON_STEPS):
        unsettled = stabilising & ~(residual <= RESIDUAL_TOLERANCE)  # refined as each would be alone
        if not bool(unsettled.any()):
            break
        refined = _newton_step(P, A, B, Q, R)
        refined_residual = dare_residual(refined, A, B, Q, R)
        better = unsettled & (refined_residual < residual)
        P = torch.where(better[..., None, None], refined, P)
        residual = torch.where(better, refined_residual, residual)
    good = stabilising & (residual <= RESIDUAL_TOLERANCE)
    if bool(good.all()):
        return P
    index = tuple(int(i) for i in torch.nonzero(~good)[0])
    where = _checks.at_batch_index(index)
    if not is_stabilisable(A[index], B[index]):
        raise NotStabilizableError(f"(A, B) is not stabilisable{where}: no LQR gain exists")
    radius = torch.linalg.eigvals(closed_loop(P[index], A[index], B[index], Q[index], R[index]))
    raise InaccurateSolutionError(
        f"the DARE solver did not converge{where}: relative residual {float(residual[index]):.2e},"
        f" closed-loop spectral radius {float(radius.abs().max()):.6f}"
    )


def dare_lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, sigma: ArrayLike = 1.0) -> LQRSolution:
    """Exact infinite-horizon LQR for x' = A x + B u + w, cost x^T Q x + u^T R u.

    A (..., n, n), B (..., n, m), Q (..., n, n) > 0, R (..., m, m) > 0, sigma (...) > 0 with
    broadcast leading batch dimensions. Differentiable in every tensor input.
    """
    A, B, n, m = _checks.system(A, B)
    Q = _checks.positive_definite("Q", Q, n)
    R = _checks.positive_definite("R", R, m)
    sigma = _checks.positive_scalar("sigma", sigma)
    batch = _checks.batch_shape(A=(A, 2), B=(B, 2), Q=(Q, 2), R=(R, 2), sigma=(sigma, 0))
    A, B = A.expand(*batch, n, n), B.expand(*batch, n, m)
    Q, R = Q.expand(*batch, n, n), R.expand(*batch, m, m)
    P = fixed_point(_solve_dare, riccati_map, closed_loop, A, B, Q, R)
    K = lqr_gain(P, A, B, R)
    cost = sigma**2 * P.diagonal(dim1=-2, dim2=-1).sum(-1)
    return LQRSolution(K=K, P=P, cost=cost)
