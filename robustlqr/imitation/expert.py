"""The paper's synthetic expert, its demonstrations, and the validation cost of Table 2."""

from dataclasses import dataclass
from typing import Any

import torch

from robustlqr import F64
from robustlqr.assessment import rollout, sample_models
from robustlqr.errors import ArgumentError, InfeasibleError
from robustlqr.imitation.data import Trajectory
from robustlqr.layers import robust_lqr


@dataclass(frozen=True)
class UncertainSystem:
    """x' = A x + B u + sigma w with [A, B] in {X : (X^T - mu^T)^T D (X^T - mu^T) <= I},
    mu = [A_bar, B_bar], cost x^T Q x + u^T R u; K is the expert's gain (u = K x), if any."""

    A_bar: torch.Tensor
    B_bar: torch.Tensor
    D: torch.Tensor
    sigma: float
    Q: torch.Tensor
    R: torch.Tensor
    K: torch.Tensor | None = None

    def as_dict(self) -> dict[str, Any]:
        values = {"A_bar": self.A_bar, "B_bar": self.B_bar, "D": self.D, "Q": self.Q, "R": self.R}
        out = {k: v.tolist() for k, v in values.items()} | {"sigma": self.sigma}
        return out | ({"K": self.K.tolist()} if self.K is not None else {})


def synthetic_expert(
    n: int = 3,
    m: int = 3,
    seed: int = 0,
    sigma: float = 0.1,
    D_range: tuple[float, float] = (8.0, 20.0),
    radius: float = 0.9,
) -> UncertainSystem:
    """Seeded random (A_bar*, B_bar*) with A_bar* of spectral radius `radius`, B_bar* standard
    Gaussian, diagonal D* with entries uniform in D_range, Q = R = I, and the expert gain
    K* = robust_lqr(A_bar*, B_bar*, I, I, D*, sigma). Draws again (same generator) while the
    robust program is infeasible."""
    g = torch.Generator().manual_seed(seed)
    for _ in range(50):
        A = torch.randn(n, n, dtype=F64, generator=g)
        A = radius * A / torch.linalg.eigvals(A).abs().max()
        B = torch.randn(n, m, dtype=F64, generator=g)
        low, high = D_range
        D = torch.diag(low + (high - low) * torch.rand(n + m, dtype=F64, generator=g))
        Q, R = torch.eye(n, dtype=F64), torch.eye(m, dtype=F64)
        try:
            K = robust_lqr(A, B, Q, R, D, sigma).K
        except InfeasibleError:
            continue
        return UncertainSystem(A, B, D, sigma, Q, R, K.detach())
    raise InfeasibleError(f"no robustly stabilisable system drawn for seed {seed}; widen D_range")


def demonstrations(
    system: UncertainSystem,
    count: int,
    horizon: int,
    generator: torch.Generator,
    action_noise: float = 0.0,
) -> list[Trajectory]:
    """`count` rollouts of the expert gain, each on its own model drawn from the set
    (`sample_models`, interior), with noise sigma, from x_0 ~ N(0, I). `action_noise`: the
    expert acts u = K x + action_noise * N(0, I) (an expert's own spread, which also excites
    the inputs enough to identify B; the paper's expert acts exactly, 0), and the action it
    took is the one recorded."""
    n = system.A_bar.shape[0]
    A, B = sample_models(system.A_bar, system.B_bar, system.D, count, generator=generator)
    x0 = torch.randn(count, n, dtype=F64, generator=generator)
    if system.K is None:
        raise ArgumentError("the system has no expert gain K to demonstrate", "K")
    if action_noise == 0:
        with torch.no_grad():
            run = rollout(A, B, system.K, system.Q, system.R, x0, horizon, system.sigma, generator)
        return [Trajectory(run.states[i], run.actions[i]) for i in range(count)]
    m = system.B_bar.shape[1]
    states, actions, x = [x0], [], x0
    for _ in range(horizon):
        u = x @ system.K.mT + action_noise * torch.randn(count, m, dtype=F64, generator=generator)
        w = torch.randn(count, n, dtype=F64, generator=generator)
        x = (A @ x[..., None])[..., 0] + (B @ u[..., None])[..., 0] + system.sigma * w
        states.append(x)
        actions.append(u)
    path, taken = torch.stack(states, dim=1), torch.stack(actions, dim=1)
    return [Trajectory(path[i], taken[i]) for i in range(count)]


def validation_cost(
    K: torch.Tensor, system: UncertainSystem, draws: int = 200, horizon: int = 50, seed: int = 12345
) -> float:
    """The paper's Table 2 measure: the summed cost sum_{t<horizon} x_t^T Q x_t + u_t^T R u_t of
    u = K x on the true stochastic dynamics, averaged over `draws` runs. Run i draws its model
    [A_i, B_i] from the true set (`sample_models`, interior: F Gaussian scaled to spectral norm
    r = U^(1/(n(n+m)))), x_0 ~ N(0, I) and noise w_t ~ N(0, sigma^2 I), all from a generator
    seeded with `seed`, so every gain is judged on the same draws."""
    return validation_costs(K[None], system, draws, horizon, seed)[0]


def validation_costs(
    gains: torch.Tensor, system: UncertainSystem, draws: int = 200, horizon: int = 50, seed: int = 12345
) -> list[float]:
    """`validation_cost` of each gain of `gains` (G, m, n), all run on the same draws at once:
    `rollout`'s dynamics, with each step's cost as x^T (Q + K^T R K) x (one product where the
    states, actions and the two terms would be three; 64 gains took half the time)."""
    generator = torch.Generator().manual_seed(seed)
    n = system.A_bar.shape[0]
    A, B = sample_models(system.A_bar, system.B_bar, system.D, draws, generator=generator)
    x0 = torch.randn(draws, n, dtype=F64, generator=generator)
    noise = torch.randn(horizon, draws, n, dtype=F64, generator=generator)
    with torch.no_grad():
        K = gains.detach()[:, None]  # (G, 1, m, n): every gain on every draw
        closed_loop = A + B @ K
        stage = system.Q + K.mT @ system.R @ K
        x = x0.expand(len(gains), draws, n)
        total = torch.zeros(len(gains), draws, dtype=F64)
        for t in range(horizon):
            cost = (x * (stage @ x[..., None])[..., 0]).sum(-1)
            # A diverging run overflows to inf, and inf - inf to NaN; its cost is +inf either way.
            total += torch.nan_to_num(cost, nan=float("inf"))
            x = (closed_loop @ x[..., None])[..., 0] + system.sigma * noise[t]
    return total.mean(-1).tolist()
