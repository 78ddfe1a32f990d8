"""The paper's section 5.2: convex approximate dynamic programming on an uncertain stochastic
control problem, six policies.

    rlqr experiment adp --seeds 10 --horizon 20 --sigma 0.1 --iterations 200 --out results/adp
    rlqr experiment adp --seeds 10 --horizon 100 --sigma 0.5 --iterations 1000 --out results/adp100

Per seed, the problem (`synthetic_expert(3, 3, seed)` without its gain): nominal (A_bar, B_bar)
with A_bar of spectral radius 0.9, diagonal D uniform in [8, 20], noise sigma, cost
|x|^2 + |u|^2. The training loss of every policy is the log of the average cost per step of `--batch` (64)
simulated runs of `--horizon` steps, each on its own model drawn from the set (`sample_models`),
from x_0 ~ N(0, I), fresh draws each iteration, differentiated through the simulation. The
reported cost is the same average on a fixed evaluation set of --evaluation-runs (128) runs (the
same draws for every policy), every `--every` iterations.

Policies (u = pi(x)):
- LMI-LQR: u = K x, K = lmi_lqr(A, B, Q, R) with A, B, Q, R learned from a Gaussian start.
- LMI-Robust-LQR: u = K x, K = robust_lqr(A_bar, B_bar, Q, R, D, sigma), all six learned.
- SOCP: the control-Lyapunov policy of Agrawal et al. 2019 through cvxpylayers,
  u = argmin_{|u| <= 1} |P^{1/2} u|^2 + (Q^T x + q)^T u, started at the LQR solution of the
  nominal model (P = R + B^T S B, Q = 2 A^T S B, q = 0, S from the DARE).
- linear gain u = K x, MLP (32, 32, ReLU), LSTM (64 units): Adam, step 1e-4 (the paper's).
The LQR-based policies use RMSprop (lr --lr, 0.01). A policy whose cost overflows is recorded
as diverged (inf) from that iteration on, as the paper reports for its baselines.
"""

import argparse
import concurrent.futures
import contextlib
import json
import math
import multiprocessing
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol, cast

import cvxpy as cp
import matplotlib
from cvxpy.atoms.norm import norm
from cvxpy.atoms.sum_squares import sum_squares

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from cvxpylayers.torch.cvxpylayer import CvxpyLayer  # noqa: E402
from torch import nn  # noqa: E402

from robustlqr import F64  # noqa: E402
from robustlqr.assessment import sample_models  # noqa: E402
from robustlqr.errors import RobustLQRError  # noqa: E402
from robustlqr.imitation import UncertainSystem, synthetic_expert  # noqa: E402
from robustlqr.layers import dare_lqr  # noqa: E402
from robustlqr.params import LQRParameters  # noqa: E402

N = M = 3
POLICIES = ("lmi", "robust", "socp", "linear", "mlp", "lstm")
NAMES = {
    "lmi": "LMI-LQR",
    "robust": "LMI-Robust-LQR",
    "socp": "SOCP (Agrawal et al.)",
    "linear": "linear gain",
    "mlp": "MLP (32, 32)",
    "lstm": "LSTM (64)",
}


class GainPolicy(nn.Module):
    """u = K x with K from an LQR layer on learned parameters, or a learned matrix."""

    def __init__(self, layer: str | None, generator: torch.Generator):
        super().__init__()
        self.layer = layer
        if layer is None:
            self.K = nn.Parameter(0.1 * torch.randn(M, N, dtype=F64, generator=generator))
            return
        A = torch.randn(N, N, dtype=F64, generator=generator) / math.sqrt(N)
        B = torch.randn(N, M, dtype=F64, generator=generator) / math.sqrt(N)
        learn = {"A_bar", "B_bar", "Q", "R"} | ({"D", "sigma"} if layer == "robust" else set())
        self.parameters_module = LQRParameters(
            A, B, _random_spd(N, generator), _random_spd(M, generator),
            D=50 * torch.eye(N + M, dtype=F64) if layer == "robust" else None,
            sigma=0.1 if layer == "robust" else 1.0, learn=learn,
        )  # fmt: skip

    def start(self, batch: int) -> torch.Tensor:
        return self.K if self.layer is None else self.parameters_module(self.layer).K

    def act(self, state: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return x @ state.mT, state


class SOCPPolicy(nn.Module):
    """Agrawal et al.'s control-Lyapunov policy as a cvxpylayers layer, batched over runs."""

    def __init__(self, A_bar: torch.Tensor, B_bar: torch.Tensor):
        super().__init__()
        S = dare_lqr(A_bar, B_bar, torch.eye(N, dtype=F64), torch.eye(M, dtype=F64)).P
        P = torch.eye(M, dtype=F64) + B_bar.mT @ S @ B_bar
        self.P_sqrt = nn.Parameter(torch.linalg.cholesky(P).mT.clone())
        self.Q = nn.Parameter(2 * A_bar.mT @ S @ B_bar)
        self.q = nn.Parameter(torch.zeros(M, dtype=F64))
        u = cp.Variable(M)
        P_sqrt, c = cp.Parameter((M, M)), cp.Parameter(M)
        problem = cp.Problem(cp.Minimize(sum_squares(P_sqrt @ u) + c @ u), [norm(u, 2) <= 1])
        self.layer = CvxpyLayer(problem, parameters=[P_sqrt, c], variables=[u])

    def start(self, batch: int) -> None:
        return None

    def act(self, state: None, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        (u,) = self.layer(
            self.P_sqrt.expand(x.shape[0], M, M), x @ self.Q + self.q, solver_args={"solve_method": "SCS"}
        )
        return u, state


class NetworkPolicy(nn.Module):
    """u = f(x) by an MLP, or by an LSTM that carries its state along the run."""

    def __init__(self, kind: str):
        super().__init__()
        self.kind = kind
        if kind == "mlp":
            self.net = nn.Sequential(
                nn.Linear(N, 32), nn.ReLU(), nn.Linear(32, 32), nn.ReLU(), nn.Linear(32, M)
            )
        else:
            self.cell = nn.LSTMCell(N, 64)
            self.head = nn.Linear(64, M)
        self.double()

    def start(self, batch: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        if self.kind == "mlp":
            return None
        return (torch.zeros(batch, 64, dtype=F64), torch.zeros(batch, 64, dtype=F64))

    def act(
        self, state: tuple[torch.Tensor, torch.Tensor] | None, x: torch.Tensor
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        if self.kind == "mlp":
            return self.net(x), state
        h, c = self.cell(x, state)
        return self.head(h), (h, c)


class Policy(Protocol):
    """What `average_cost` runs: `start` gives the state of a batch of runs (of each policy's own
    kind: a gain, an LSTM's memory, or None), `act` u = pi(x) and the next state."""

    def start(self, batch: int) -> Any: ...

    def act(self, state: Any, x: torch.Tensor) -> tuple[torch.Tensor, Any]: ...


def _random_spd(size: int, generator: torch.Generator) -> torch.Tensor:
    G = torch.randn(size, size, dtype=F64, generator=generator) / math.sqrt(size)
    return G @ G.mT + 0.5 * torch.eye(size, dtype=F64)


def make_policy(
    kind: str, system: UncertainSystem, generator: torch.Generator
) -> GainPolicy | SOCPPolicy | NetworkPolicy:
    if kind in ("lmi", "robust"):
        return GainPolicy(kind, generator)
    if kind == "linear":
        return GainPolicy(None, generator)
    if kind == "socp":
        return SOCPPolicy(system.A_bar, system.B_bar)
    return NetworkPolicy(kind)


def draws(
    system: UncertainSystem, runs: int, horizon: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    A, B = sample_models(system.A_bar, system.B_bar, system.D, runs, generator=generator)
    x0 = torch.randn(runs, N, dtype=F64, generator=generator)
    noise = system.sigma * torch.randn(horizon, runs, N, dtype=F64, generator=generator)
    return A, B, x0, noise


def average_cost(
    policy: Policy, A: torch.Tensor, B: torch.Tensor, x0: torch.Tensor, noise: torch.Tensor
) -> torch.Tensor:
    """Average of |x_t|^2 + |u_t|^2 over runs and steps t < horizon."""
    state = policy.start(x0.shape[0])
    total: torch.Tensor | float
    x, total = x0, 0.0
    for w in noise:
        u, state = policy.act(state, x)
        total = total + (x * x).sum(-1) + (u * u).sum(-1)
        x = (A @ x[..., None])[..., 0] + (B @ u[..., None])[..., 0] + w
    # A tensor by now: with no steps (horizon 0), 0.0 / 0 has raised already.
    return cast(torch.Tensor, total / noise.shape[0]).mean()


def run(kind: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    system = synthetic_expert(N, M, seed=seed, sigma=args.sigma)
    generator = torch.Generator().manual_seed(1000 * seed + POLICIES.index(kind))
    torch.manual_seed(1000 * seed + POLICIES.index(kind))  # the networks' initial weights
    policy = make_policy(kind, system, generator)
    evaluation = draws(system, args.evaluation_runs, args.horizon, torch.Generator().manual_seed(seed))
    if kind in ("linear", "mlp", "lstm"):
        optimizer: torch.optim.Optimizer = torch.optim.Adam(policy.parameters(), lr=1e-4)
    else:
        optimizer = torch.optim.RMSprop(policy.parameters(), lr=args.lr, momentum=0.5)
    curve: list[tuple[int, float]]
    curve, failures, start = [], 0, time.perf_counter()
    for iteration in range(args.iterations + 1):
        if iteration % args.every == 0 or iteration == args.iterations:
            with torch.no_grad():
                try:
                    cost = float(average_cost(policy, *evaluation))
                except RobustLQRError:
                    cost = float("nan")
            curve.append((iteration, cost if math.isfinite(cost) else float("inf")))
            if not math.isfinite(cost):
                break  # diverged: the paper's nan / inf
        if iteration == args.iterations:
            break
        optimizer.zero_grad()
        try:
            # The log keeps the gradient's scale steady while the cost falls by many orders of
            # magnitude from an unstable start (RMSprop's running scale would lag behind).
            loss = average_cost(policy, *draws(system, args.batch, args.horizon, generator)).log()
            loss.backward()  # type: ignore[no-untyped-call]
        except RobustLQRError:
            failures += 1  # the layer failed at these parameters: skip the step
            continue
        if all(p.grad is None or torch.isfinite(p.grad).all() for p in policy.parameters()):
            optimizer.step()
        else:
            failures += 1
    return {
        "curve": curve,
        "final": curve[-1][1],
        "failed_steps": failures,
        "seconds": time.perf_counter() - start,
    }


def references(seed: int, args: argparse.Namespace) -> dict[str, float]:
    """Untrained yardsticks on the same evaluation draws: the LQR gain of the true nominal
    model, and the robust gain of the true set (the best certified gain)."""
    system = synthetic_expert(N, M, seed=seed, sigma=args.sigma)
    assert system.K is not None  # synthetic_expert's system always has the expert's gain
    evaluation = draws(system, args.evaluation_runs, args.horizon, torch.Generator().manual_seed(seed))
    gains = {
        "true nominal LQR gain": dare_lqr(system.A_bar, system.B_bar, system.Q, system.R).K,
        "true robust gain": system.K,
    }
    out = {}
    with torch.no_grad():
        for name, K in gains.items():
            fixed = GainPolicy(None, torch.Generator())
            fixed.K.data = K.clone()
            out[name] = float(average_cost(fixed, *evaluation))
    return out


def summary(
    results: dict[str, list[dict[str, Any]]], yardsticks: list[dict[str, float]] | None = None
) -> str:
    lines = ["| policy | final average cost (mean ± std) | diverged runs | failed steps | seconds per run |"]
    lines.append("|---|---:|---:|---:|---:|")
    for kind, runs in results.items():
        finals = [r["final"] for r in runs]
        finite = [f for f in finals if math.isfinite(f)]
        text = "n/a"
        if finite:
            std = statistics.stdev(finite) if len(finite) > 1 else 0.0
            text = f"{statistics.mean(finite):.3f} ± {std:.3f}"
        seconds = statistics.mean(r["seconds"] for r in runs)
        failed = sum(r["failed_steps"] for r in runs)
        lines.append(f"| {NAMES[kind]} | {text} | {len(finals) - len(finite)} | {failed} | {seconds:.1f} |")
    for name in (yardsticks or [{}])[0]:
        values = [y[name] for y in yardsticks or []]
        std = statistics.stdev(values) if len(values) > 1 else 0.0
        lines.append(f"| {name} (not trained) | {statistics.mean(values):.3f} ± {std:.3f} | | | |")
    return "\n".join(lines)


def plot(results: dict[str, list[dict[str, Any]]], path: Path) -> None:
    """Cost curves: mean over the seeds that did not diverge, the standard deviation shaded.
    The y axis stops at 50 times the largest final mean, so that the first iterations (costs up
    to 1e20 from unstable random starts) do not flatten the rest."""
    figure, axis = plt.subplots(figsize=(7, 4.5))
    finals, lowest = [], math.inf
    for kind, runs in results.items():
        finite = [r for r in runs if math.isfinite(r["final"])]
        if not finite:
            continue
        iterations = [i for i, _ in finite[0]["curve"]]
        values = torch.tensor([[c for _, c in r["curve"]] for r in finite], dtype=F64)
        mean = values.mean(0)
        std = values.std(0) if len(finite) > 1 else torch.zeros_like(mean)
        axis.plot(iterations, mean, label=f"{NAMES[kind]} ({len(finite)}/{len(runs)} runs)")
        axis.fill_between(iterations, (mean - std).clamp_min(float(values.min())), mean + std, alpha=0.2)
        finals.append(float(mean[-1]))
        lowest = min(lowest, float(values.min()))
    if finals:
        axis.set_ylim(0.5 * lowest, 50 * max(finals))
    axis.set_xlabel("iteration")
    axis.set_ylabel("average cost per step (evaluation draws)")
    axis.set_yscale("log")
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--sigma", type=float, default=0.1)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--evaluation-runs", type=int, default=128)
    parser.add_argument("--lr", type=float, default=0.01)
    parser.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
    parser.add_argument("--out", type=Path, default=Path("results/adp"))
    parser.add_argument("--jobs", type=int, default=1, help="processes running seeds side by side")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    stem = f"adp_T{args.horizon}"
    results: dict[str, list[dict[str, Any]]] = {}
    yardsticks = [references(seed, args) for seed in range(args.seeds)]
    # Seeds are independent: with --jobs > 1 they run in that many processes (same numbers); with
    # one, in this process (a process of its own would cost a Python start-up and nothing more).
    with contextlib.ExitStack() as stack:
        runs: Callable[..., Iterator[dict[str, Any]]] = map
        if args.jobs > 1:
            context = multiprocessing.get_context("spawn")
            pool = stack.enter_context(concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=context))
            runs = pool.map
        for kind in args.policies:
            results[kind] = []
            for outcome in runs(run, [kind] * args.seeds, range(args.seeds), [args] * args.seeds):
                results[kind].append(outcome)
                table = write(args, stem, results, yardsticks, time.perf_counter() - start)  # after each run
            print(f"  {kind} done ({time.perf_counter() - start:.0f} s)", flush=True)
    print(table)
    print(f"\n{args.seeds} seeds, T = {args.horizon}, sigma = {args.sigma}, {args.iterations} iterations")
    print(f"{time.perf_counter() - start:.0f} s; wrote {stem}.json, {stem}.md, {stem}_cost.png to {args.out}")


def write(
    args: argparse.Namespace,
    stem: str,
    results: dict[str, list[dict[str, Any]]],
    yardsticks: list[dict[str, float]],
    elapsed: float,
) -> str:
    """JSON, table and plot of the runs done so far (a long run keeps what it finished)."""
    record = {"arguments": {k: str(v) for k, v in vars(args).items()}, "seconds": elapsed, "results": results}
    record["references"] = yardsticks
    (args.out / f"{stem}.json").write_text(json.dumps(record, indent=1).replace("Infinity", '"inf"'))
    table = summary(results, yardsticks)
    (args.out / f"{stem}.md").write_text(table + "\n")
    plot(results, args.out / f"{stem}_cost.png")
    return table


if __name__ == "__main__":
    main()
