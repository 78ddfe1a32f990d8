"""What a gain does to a closed loop: its poles, its noise-free response, and their spread over
models sampled from an uncertainty set. Views of a controller, not layers: nothing here is
meant to be differentiated through.

The responses are the two textbook ones, for u = K x on x' = A x + B u:

- from an initial state: x_0 given, x_{t+1} = (A + B K) x_t, u_t = K x_t;
- to a constant input disturbance d (a "step" on the inputs, from x_0 = 0): the applied input is
  u_t = K x_t + d, so x_{t+1} = (A + B K) x_t + B d.

`unit_responses` runs one of each per state coordinate (x_0 = e_i) and per input (d = e_j), and
`spread` runs them on models drawn from the set {D} and summarises them by percentiles.
"""

from dataclasses import dataclass

import torch

from robustlqr import F64, _checks
from robustlqr._checks import ArrayLike
from robustlqr.assessment import sample_models
from robustlqr.errors import ArgumentError, ShapeError

PERCENTILES = (5.0, 50.0, 95.0)
"""The percentiles of the spread over sampled models: its 90 % band and its median."""


def closed_loop_poles(A: ArrayLike, B: ArrayLike, K: ArrayLike) -> torch.Tensor:
    """Eigenvalues of A + B K, complex, shape (..., n), largest modulus first (so that
    `poles[..., 0].abs()` is the spectral radius); ties in modulus (conjugate pairs) keep
    torch's order."""
    A, B, n, m = _checks.system(A, B)
    K = _checks.matrix("K", K, rows=m, cols=n)
    _checks.batch_shape(A=(A, 2), B=(B, 2), K=(K, 2))
    eigenvalues = torch.linalg.eigvals((A + B @ K).detach())
    order = torch.argsort(eigenvalues.abs(), dim=-1, descending=True, stable=True)
    return torch.gather(eigenvalues, -1, order)


@dataclass(frozen=True)
class Response:
    """A noise-free closed-loop run: states (..., T+1, n) = x_0..x_T and the applied inputs
    (..., T, m) = u_0..u_(T-1). Values of a diverging run overflow to +-inf, never NaN."""

    states: torch.Tensor
    actions: torch.Tensor


def closed_loop_response(
    A: ArrayLike,
    B: ArrayLike,
    K: ArrayLike,
    x0: ArrayLike,
    steps: int,
    disturbance: ArrayLike | None = None,
) -> Response:
    """x_{t+1} = (A + B K) x_t + B d, u_t = K x_t + d, for t = 0..steps-1 (d = 0 without a
    disturbance). A (..., n, n), B (..., n, m), K (..., m, n), x0 (..., n) and the disturbance
    d (..., m) broadcast over their leading dimensions, so a batch of models (from
    `sample_models`) or of initial states runs at once."""
    A, B, n, m = _checks.system(A, B)
    K = _checks.matrix("K", K, rows=m, cols=n)
    x0 = _vector("x0", x0, n)
    d = torch.zeros(m, dtype=F64) if disturbance is None else _vector("disturbance", disturbance, m)
    steps = _checks.positive_int("steps", steps)
    batch = _checks.batch_shape(A=(A, 2), B=(B, 2), K=(K, 2), x0=(x0, 1), disturbance=(d, 1))
    A, B, K = A.detach(), B.detach(), K.detach()
    closed_loop = (A + B @ K).expand(*batch, n, n)
    K = K.expand(*batch, m, n)
    drift = (B @ d.detach()[..., None])[..., 0].expand(*batch, n)
    d = d.detach().expand(*batch, m)
    x = x0.detach().expand(*batch, n)
    states, actions = [x], []
    with torch.no_grad():
        for _ in range(steps):
            actions.append(_nan_as_inf((K @ x[..., None])[..., 0] + d))
            x = _nan_as_inf((closed_loop @ x[..., None])[..., 0] + drift)
            states.append(x)
    return Response(torch.stack(states, -2), torch.stack(actions, -2))


def unit_experiments(n: int, m: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The n + m unit experiments as (x0 (n+m, n), d (n+m, m)): first x_0 = e_i with d = 0 for
    each state coordinate i, then x_0 = 0 with d = e_j for each input j."""
    x0 = torch.cat([torch.eye(n, dtype=F64), torch.zeros(m, n, dtype=F64)])
    d = torch.cat([torch.zeros(n, m, dtype=F64), torch.eye(m, dtype=F64)])
    return x0, d


def unit_responses(A: ArrayLike, B: ArrayLike, K: ArrayLike, steps: int) -> Response:
    """`closed_loop_response` of each unit experiment (`unit_experiments`): states
    (..., n+m, T+1, n) and actions (..., n+m, T, m) for A (..., n, n), B (..., n, m)."""
    A, B, n, m = _checks.system(A, B)
    K = _checks.matrix("K", K, rows=m, cols=n)
    x0, d = unit_experiments(n, m)
    return closed_loop_response(A[..., None, :, :], B[..., None, :, :], K[..., None, :, :], x0, steps, d)


@dataclass(frozen=True)
class Spread:
    """A gain on `samples` models drawn from the set: A (S, n, n), B (S, n, m); the closed
    loops' spectral radii (S,) and poles (S, n) (largest modulus first); and per unit experiment
    (`unit_experiments`, E = n + m) and step t = 0..T the percentiles (`percentiles`, P of them)
    of |x_t| over the models, `state_norms` (P, E, T+1), +inf where models diverge past
    float64."""

    A: torch.Tensor
    B: torch.Tensor
    spectral_radii: torch.Tensor
    poles: torch.Tensor
    percentiles: tuple[float, ...]
    state_norms: torch.Tensor

    @property
    def samples(self) -> int:
        return int(self.spectral_radii.shape[0])

    @property
    def fraction_stable(self) -> float:
        """The share of sampled models whose closed loop is stable (spectral radius < 1)."""
        return float((self.spectral_radii < 1).to(F64).mean())

    @property
    def radius_min(self) -> float:
        return float(self.spectral_radii.min())

    @property
    def radius_median(self) -> float:
        """The median spectral radius (the lower of the two middle ones for an even count)."""
        return float(self.spectral_radii.median())

    @property
    def radius_max(self) -> float:
        return float(self.spectral_radii.max())


def spread(
    A_bar: ArrayLike,
    B_bar: ArrayLike,
    K: ArrayLike,
    D: ArrayLike,
    samples: int,
    steps: int,
    percentiles: tuple[float, ...] = PERCENTILES,
    generator: torch.Generator | None = None,
) -> Spread:
    """K on `samples` models from {[A, B] : (X^T - mu^T)^T D (X^T - mu^T) <= I} drawn by
    `sample_models` (interior), with the spread of its unit responses over `steps` steps.
    One nominal model and one gain (no batch). Memory: the norms only, S (n+m) (T+1) numbers."""
    A_bar, B_bar, n, m = _checks.system(A_bar, B_bar)
    K = _checks.matrix("K", K, rows=m, cols=n)
    if K.ndim != 2:
        raise ShapeError("spread takes one gain K (no batch)", "K")
    samples = _checks.positive_int("samples", samples)
    steps = _checks.positive_int("steps", steps)
    if not percentiles or not all(0.0 <= p <= 100.0 for p in percentiles):
        raise ArgumentError(f"percentiles must lie in [0, 100], got {percentiles}", "percentiles")
    A, B = sample_models(A_bar, B_bar, D, samples, generator=generator)
    K = K.detach()
    closed_loop = A + B @ K  # (S, n, n)
    poles = closed_loop_poles(A, B, K)
    x0, d = unit_experiments(n, m)  # (E, n), (E, m)
    drift = (B[:, None] @ d[None, :, :, None])[..., 0]  # (S, E, n)
    x = x0.expand(A.shape[0], n + m, n)
    norms = [torch.linalg.vector_norm(x, dim=-1)]
    for _ in range(steps):
        x = _nan_as_inf((closed_loop[:, None] @ x[..., None])[..., 0] + drift)
        norms.append(_nan_as_inf(torch.linalg.vector_norm(x, dim=-1)))
    state_norms = torch.stack(norms, -1)  # (S, E, T+1)
    q = torch.tensor(percentiles, dtype=F64) / 100.0
    # "lower": every percentile is one of the sampled values, infinite ones included (a linear
    # interpolation between two infinities would be NaN).
    bands = torch.quantile(state_norms, q, dim=0, interpolation="lower")
    return Spread(A, B, poles.abs()[:, 0], poles, tuple(percentiles), bands)


def relative_error(K: ArrayLike, K_reference: ArrayLike) -> float:
    """|K - K_ref| / |K_ref| (Frobenius norms); |K - K_ref| where K_ref = 0."""
    K_reference = _checks.matrix("K_reference", K_reference)
    K = _checks.matrix("K", K, rows=K_reference.shape[-2], cols=K_reference.shape[-1])
    if K.ndim != 2 or K_reference.ndim != 2:
        raise ShapeError("relative_error takes two matrices (no batch)")
    distance = float(torch.linalg.matrix_norm(K - K_reference))
    scale = float(torch.linalg.matrix_norm(K_reference))
    return distance / scale if scale > 0 else distance


def _vector(name: str, value: ArrayLike, size: int) -> torch.Tensor:
    tensor = _checks.as_float64(name, value)
    if tensor.ndim < 1 or tensor.shape[-1] != size:
        raise ShapeError(f"{name} must have shape (..., {size}), got {tuple(tensor.shape)}", name)
    return tensor


def _nan_as_inf(values: torch.Tensor) -> torch.Tensor:
    """A diverged run's inf - inf is NaN; it diverged either way (+inf)."""
    return torch.nan_to_num(values, nan=float("inf"), posinf=float("inf"), neginf=float("-inf"))
