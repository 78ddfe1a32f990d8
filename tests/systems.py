"""Random test problems, seeded."""

import functools

import torch

from robustlqr import F64
from robustlqr.experiments import problems


def random_system(n: int, m: int, seed: int, batch: tuple = ()):
    """(A, B) Gaussian with A of spectral radius in [0.5, 1.5): often open-loop unstable,
    stabilisable with probability one."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(*batch, n, n, dtype=F64, generator=g)
    radius = 0.5 + torch.rand(tuple(batch), dtype=F64, generator=g)
    A = radius[..., None, None] * A / torch.linalg.eigvals(A).abs().amax(-1)[..., None, None]
    B = torch.randn(*batch, n, m, dtype=F64, generator=g)
    return A, B


def spd(size: int, seed: int, low: float = 0.5, high: float = 2.0):
    """A random symmetric positive definite matrix with eigenvalues in [low, high]."""
    g = torch.Generator().manual_seed(seed)
    U, _ = torch.linalg.qr(torch.randn(size, size, dtype=F64, generator=g))
    eigenvalues = low + (high - low) * torch.rand(size, dtype=F64, generator=g)
    return U @ torch.diag(eigenvalues) @ U.mT


def eye(size: int):
    return torch.eye(size, dtype=F64)


def robust_batch(size: int, seed: int, n: int = 3, m: int = 3, D_range=(8.0, 20.0), radius: float = 0.8):
    """`problems.robust_batch`, computed once per argument list (the feasibility screen solves an
    SDP per draw); a fresh copy each call."""
    return {
        name: value.clone() for name, value in _robust_batch(size, seed, n, m, tuple(D_range), radius).items()
    }


@functools.cache
def _robust_batch(size, seed, n, m, D_range, radius):
    return problems.robust_batch(size, seed, n, m, D_range, radius)


def paper_setting_problem(regime: int, seed: int = 0) -> dict:
    """One problem of `robust_batch` whose optimum is in `regime` (1: lambda D - Xi > 0,
    2: singular), as robust_lqr's arguments with sigma 0.1."""
    from robustlqr.layers import robust_lqr

    batch = robust_batch(64, seed)
    solution = robust_lqr(**batch, sigma=1.0)
    index = int(torch.nonzero(solution.regime == regime)[0])
    return {name: value[index].clone() for name, value in batch.items()} | {
        "sigma": torch.tensor(0.1, dtype=F64)
    }
