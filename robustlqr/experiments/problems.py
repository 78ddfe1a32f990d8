"""Random robust LQR problems, seeded: the paper's synthetic draws, kept to the feasible ones."""

from typing import Any, cast

import torch

from robustlqr import F64
from robustlqr.errors import InfeasibleError
from robustlqr.layers import robust_lqr


def stable_system(
    n: int, m: int, seed: int, radius: float = 0.9, batch: tuple[int, ...] = ()
) -> tuple[torch.Tensor, torch.Tensor]:
    """(A, B) with A scaled to spectral radius `radius` and B standard Gaussian."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(*batch, n, n, dtype=F64, generator=g)
    A = radius * A / torch.linalg.eigvals(A).abs().amax(-1)[..., None, None]
    B = torch.randn(*batch, n, m, dtype=F64, generator=g)
    return A, B


def robust_batch(
    size: int,
    seed: int,
    n: int = 3,
    m: int = 3,
    D_range: tuple[float, float] = (8.0, 20.0),
    radius: float = 0.8,
) -> dict[str, torch.Tensor]:
    """A batch of feasible robust problems: A of spectral radius `radius`, B Gaussian, Q = R = I,
    D diagonal uniform in D_range (the paper's Table 2 setting by default); as a dict of
    robust_lqr's tensor arguments. Draws that the SDP finds infeasible are skipped."""
    A, B = stable_system(n, m, seed, radius, batch=(2 * size,))
    g = torch.Generator().manual_seed(seed + 1)
    low, high = D_range
    D = torch.diag_embed(low + (high - low) * torch.rand(2 * size, n + m, dtype=F64, generator=g))
    eye_n, eye_m = torch.eye(n, dtype=F64), torch.eye(m, dtype=F64)
    return feasible_problems({"A_bar": A, "B_bar": B, "Q": eye_n, "R": eye_m, "D": D}, size)


def feasible_problems(arguments: dict[str, torch.Tensor], size: int) -> dict[str, torch.Tensor]:
    """The first `size` batch elements of robust_lqr's `arguments` that the SDP finds feasible
    (Q and R shared), with Q and R expanded to the batch."""
    batched = {k: v for k, v in arguments.items() if k not in ("Q", "R")}
    count = len(next(iter(batched.values())))
    Q, R = arguments["Q"], arguments["R"]
    feasible = []
    for i in range(count):
        try:
            # Any: mypy cannot tell that these keys (robust_lqr's tensor arguments) leave warm_start alone.
            element = cast(dict[str, Any], {k: v[i] for k, v in batched.items()})
            robust_lqr(**element, Q=Q, R=R, sigma=1.0, method="sdp")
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
