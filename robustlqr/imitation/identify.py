"""System identification from demonstrations: least squares, the noise, and a confidence set.

Every step of every trajectory gives one regression x_{t+1} = [A, B] z_t + noise, z_t = [x_t; u_t].
With Z (N x (n+m)) the stacked z_t and Y (N x n) the stacked x_{t+1}:

- [A_hat, B_hat]^T = Z^+ Y, the (minimum-norm) least-squares estimate;
- sigma_hat^2 = |Y - Z [A_hat, B_hat]^T|_F^2 / (n (N - rank Z)), the noise of the model
  x' = A x + B u + sigma w, w ~ N(0, I);
- D_hat = Z^T Z / (sigma_hat^2 c), c the chi-square quantile with n (n+m) degrees of freedom at
  `confidence`. Under that model (and a flat prior), vec([A, B] - [A_hat, B_hat]) lies in the
  ellipsoid trace(E Z^T Z E^T) <= sigma_hat^2 c with probability `confidence`, and since a
  positive semidefinite matrix is at most its trace, that ellipsoid lies inside the paper's set
  {X : (X - X_hat) D_hat (X - X_hat)^T <= I}. (Dean et al. 2019, "On the sample complexity of the
  linear quadratic regulator"; Umenberger et al. 2019, "Robust exploration in linear quadratic
  reinforcement learning", use the same set.)

Data that do not excite every direction of z (a noiseless linear expert, u = K x exactly: rank
n of n+m; fewer steps than n+m) leave [A, B] undetermined along Z's null space. Then the
estimate is the minimum-norm one (zero along those directions), and D_hat's eigenvalues there
are set to its smallest identified one: a regularisation, not a confidence, and reported as such
(`identifiable` False, `rank`). Two more guards keep D_hat usable by the robust program: sigma_hat
is at least `SIGMA_FLOOR` times the RMS of x_{t+1} (noiseless data), and D_hat's eigenvalues
are at most `MAX_D_EIGENVALUE` (a set of radius 1e-3 in the engine's normalised units, where
the robust cost bound exceeds the nominal cost by about 0.2 %).
"""

import dataclasses
from dataclasses import dataclass

import torch
from scipy.stats import chi2

from robustlqr.errors import ArgumentError, ShapeError
from robustlqr.imitation.data import Trajectory

RANK_TOLERANCE = 1e-8  # singular values of Z below this times the largest are taken as zero
SIGMA_FLOOR = 1e-6
MAX_D_EIGENVALUE = 1e6


@dataclass(frozen=True)
class Identification:
    """The least-squares model of the demonstrations and its confidence set (module docstring).

    A_hat (n, n), B_hat (n, m), sigma_hat (a 0-d tensor), D_hat (n+m, n+m); `samples` steps used;
    `rank` of the regressor Z, `identifiable` when it is n + m; D_condition, the condition number
    of D_hat (how much better some directions of [A, B] are known than others)."""

    A_hat: torch.Tensor
    B_hat: torch.Tensor
    sigma_hat: torch.Tensor
    D_hat: torch.Tensor
    confidence: float
    samples: int
    rank: int

    @property
    def identifiable(self) -> bool:
        return self.rank == self.D_hat.shape[0]

    def at_confidence(self, confidence: float) -> "Identification":
        """The same model with its set at another confidence: D_hat scales by the ratio of the
        chi-square quantiles (and keeps the `MAX_D_EIGENVALUE` cap)."""
        dof = self.A_hat.shape[0] * self.D_hat.shape[0]
        ratio = float(chi2.ppf(self.confidence, dof) / chi2.ppf(confidence, dof))
        eigenvalues, vectors = torch.linalg.eigh(self.D_hat)
        D_hat = vectors @ torch.diag((ratio * eigenvalues).clamp(max=MAX_D_EIGENVALUE)) @ vectors.mT
        return dataclasses.replace(self, D_hat=(D_hat + D_hat.mT) / 2, confidence=confidence)

    @property
    def D_condition(self) -> float:
        eigenvalues = torch.linalg.eigvalsh(self.D_hat)
        return float(eigenvalues[-1] / eigenvalues[0])


def regression(trajectories: list[Trajectory]) -> tuple[torch.Tensor, torch.Tensor]:
    """Z (N, n+m): the stacked [x_t; u_t]; Y (N, n): the stacked x_{t+1}."""
    Z = torch.cat([torch.cat([t.states[:-1], t.actions], dim=-1) for t in trajectories])
    Y = torch.cat([t.states[1:] for t in trajectories])
    return Z, Y


def identify(trajectories: list[Trajectory], confidence: float = 0.95) -> Identification:
    if not 0 < confidence < 1:
        raise ArgumentError(f"confidence must be in (0, 1), got {confidence}", "confidence")
    Z, Y = regression(trajectories)
    samples, k = Z.shape
    n = Y.shape[1]
    if samples == 0:
        raise ShapeError("trajectories: no step to identify a model from")
    # With fewer steps than n + m, the full SVD completes V to a basis of R^(n+m) (U is small then).
    U, singular, Vh = torch.linalg.svd(Z, full_matrices=samples < k)
    U = U[:, : singular.shape[0]]
    kept = singular > RANK_TOLERANCE * singular[0]
    rank = int(kept.sum())
    inverse = torch.where(kept, 1.0 / singular, torch.zeros_like(singular))
    X_hat = (Vh[: singular.shape[0]].mT * inverse) @ (U.mT @ Y)  # (k, n) = [A_hat, B_hat]^T

    residual = Y - Z @ X_hat
    sigma = (residual.square().sum() / (n * max(samples - rank, 1))).sqrt()
    sigma = torch.maximum(sigma, SIGMA_FLOOR * Y.square().mean().sqrt())

    # Z^T Z = V diag(s^2) V^T; the directions Z does not excite get the least excited one's s^2.
    gram = torch.zeros(k, dtype=Z.dtype)
    gram[:rank] = singular[:rank] ** 2
    gram[rank:] = gram[rank - 1]
    c = float(chi2.ppf(confidence, n * k))
    eigenvalues = (gram / (sigma**2 * c)).clamp(max=MAX_D_EIGENVALUE)
    D_hat = Vh.mT @ torch.diag(eigenvalues) @ Vh
    return Identification(
        A_hat=X_hat[:n].mT.contiguous(),
        B_hat=X_hat[n:].mT.contiguous(),
        sigma_hat=sigma,
        D_hat=(D_hat + D_hat.mT) / 2,
        confidence=confidence,
        samples=samples,
        rank=rank,
    )
