"""Random test problems, seeded."""

import functools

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


def robust_batch(size: int, seed: int, n: int = 3, m: int = 3, D_range=(8.0, 20.0), radius: float = 0.8):
    """A batch of feasible robust problems: A of spectral radius `radius`, B Gaussian, Q = R = I,
    D diagonal uniform in D_range (the paper's Table 2 setting by default); as a dict of
    robust_lqr's tensor arguments. Draws that the SDP finds infeasible are skipped."""
    return {
        name: value.clone() for name, value in _robust_batch(size, seed, n, m, tuple(D_range), radius).items()
    }


@functools.cache
def _robust_batch(size, seed, n, m, D_range, radius):
    A, B = stable_system(n, m, seed, radius, batch=(2 * size,))
    g = torch.Generator().manual_seed(seed + 1)
    low, high = D_range
    D = torch.diag_embed(low + (high - low) * torch.rand(2 * size, n + m, dtype=F64, generator=g))
    return feasible_problems({"A_bar": A, "B_bar": B, "Q": eye(n), "R": eye(m), "D": D}, size)


def feasible_problems(arguments: dict, size: int) -> dict:
    """The first `size` batch elements of robust_lqr's `arguments` that the SDP finds feasible
    (Q and R shared), with Q and R expanded to the batch."""
    from robustlqr.errors import InfeasibleError
    from robustlqr.layers import robust_lqr

    batched = {k: v for k, v in arguments.items() if k not in ("Q", "R")}
    count = len(next(iter(batched.values())))
    Q, R = arguments["Q"], arguments["R"]
    feasible = []
    for i in range(count):
        try:
            robust_lqr(**{k: v[i] for k, v in batched.items()}, Q=Q, R=R, sigma=1.0, method="sdp")
        except InfeasibleError:
            continue
        feasible.append(i)
        if len(feasible) == size:
            break
    if len(feasible) < size:
        raise ValueError(f"only {len(feasible)} of {count} draws are feasible, {size} wanted")
    keep = torch.tensor(feasible)
    n, m = Q.shape[-1], R.shape[-1]
    return {k: v[keep] for k, v in batched.items()} | {"Q": Q.expand(size, n, n), "R": R.expand(size, m, m)}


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
