"""Random test problems, seeded."""

import torch

F64 = torch.float64


def stable_system(n: int, m: int, seed: int, radius: float = 0.9, batch: tuple = ()):
    """(A, B) with A scaled to spectral radius `radius` and B standard Gaussian."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(*batch, n, n, dtype=F64, generator=g)
    A = radius * A / torch.linalg.eigvals(A).abs().amax(-1)[..., None, None]
    B = torch.randn(*batch, n, m, dtype=F64, generator=g)
    return A, B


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
