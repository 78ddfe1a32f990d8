"""The paper's Table 1 for this code: seconds per batch of 128 random problems, n = m = 3; then
the robust layer's two methods on the paper's Table 2 setting, on single larger problems and in
a whole fit.

    rlqr experiment table1 [--repeats 5] [--skip-defaults] [--sizes 10x5,20x10,20x20]
    python -m robustlqr.experiments.table1 ...

Forward = the layer's output without gradients (inference); forward+backward = the output with
gradients enabled, then backward of a scalar that uses every output. Every row runs in this one
process on the same batch; each time is the median of --repeats runs after a warm-up run. In the
robust layer's section each row and its dare_lqr baseline are timed in alternation.

Baselines side by side:
- the robust layer's SDP through cvxpylayers' default settings (SCS, lsqr derivative), which give
  wrong gradients (tests/library/test_gradients.py): what the SDP method's settings are measured against;
- mpc.pytorch (locuslab/mpc.pytorch, unconstrained LQR, lqr_iter=1) at T = 10 / 50 / 100 when
  MPC_PYTORCH_DIR names a checkout of it (its PyPI package does not install).

The robust layer's section (forward+backward of K, W and the bound, against dare_lqr on the same
problems): method="kkt" cold and warm-started (from the solution before a step that scales A by
1 + 1e-3, as a training step would move it) and method="sdp", on a batch of 128 feasible draws
of the Table 2 setting (spectral radius 0.8, Q = R = I, D diagonal in [8, 20]); one feasible
draw of the same kind per size in --sizes; and a robust fit of --fit-iterations iterations on
demonstrations of a random 10-state, 5-input system, wall-clock seconds.
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from datetime import date
from pathlib import Path
from typing import Any, cast

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from robustlqr import F64  # noqa: E402
from robustlqr.experiments import problems as robust_problems  # noqa: E402
from robustlqr.experiments.systems import expert_demonstrations, random_system  # noqa: E402
from robustlqr.imitation import FitSpec, fit  # noqa: E402
from robustlqr.layers import RobustLQRSolution, dare_lqr, finite_horizon_lqr, lmi_lqr, robust_lqr  # noqa: E402
from robustlqr.programs import robust_program, robust_program_inputs  # noqa: E402

BATCH, N, M = 128, 3, 3
HORIZONS = (10, 50, 100)
WARM_STEP = 1e-3


def problems(seed: int = 0) -> dict[str, torch.Tensor]:
    """Stable A (spectral radius 0.8), Gaussian B, Q = R = I, diagonal D in [20, 60], sigma 0.1."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(BATCH, N, N, dtype=F64, generator=g)
    A = 0.8 * A / torch.linalg.eigvals(A).abs().amax(-1)[:, None, None]
    B = torch.randn(BATCH, N, M, dtype=F64, generator=g)
    D = torch.diag_embed(20 + 40 * torch.rand(BATCH, N + M, dtype=F64, generator=g))
    x0 = torch.randn(BATCH, N, dtype=F64, generator=g)
    return {"A": A, "B": B, "Q": torch.eye(N, dtype=F64), "R": torch.eye(M, dtype=F64), "D": D, "x0": x0}


def seconds(run: Callable[[], object], repeats: int) -> float:
    run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def paired_seconds(
    run: Callable[[], object], baseline: Callable[[], object], repeats: int
) -> tuple[float, float]:
    """Medians of `run` and `baseline` timed in alternation, each pair back to back: this
    machine's speed drifts (dare_lqr's batch measured 3 ms after a busy second and 8-15 ms after
    an idle one), and alternating lets the drift hit both alike."""
    run(), baseline()
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for callable_, spent in ((baseline, times[1]), (run, times[0])):
            start = time.perf_counter()
            callable_()
            spent.append(time.perf_counter() - start)
    return statistics.median(times[0]), statistics.median(times[1])


def measure(
    layer: Callable[..., tuple[torch.Tensor, ...]], data: dict[str, torch.Tensor], repeats: int
) -> tuple[float, float]:
    """(forward, forward+backward) seconds of layer(**inputs) -> tensors to sum."""

    def forward() -> None:
        with torch.no_grad():
            layer(**data)

    def forward_backward() -> None:
        inputs = {k: v.clone().requires_grad_(True) for k, v in data.items()}
        # Every layer gives at least one tensor, so the sum is a tensor (not sum's empty 0).
        cast(torch.Tensor, sum(out.sum() for out in layer(**inputs))).backward()  # type: ignore[no-untyped-call]

    return seconds(forward, repeats), seconds(forward_backward, repeats)


def dare_row(
    A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, **_: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    s = dare_lqr(A, B, Q, R, 0.1)
    return s.K, s.cost


def lmi_row(
    A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, **_: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    s = lmi_lqr(A, B, Q, R, 0.1)
    return s.K, s.cost


def robust_row(
    A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, D: torch.Tensor, **_: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    s = robust_lqr(A, B, Q, R, D, 0.1)
    return s.K, s.cost


def robust_sdp_row(
    A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, D: torch.Tensor, **_: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    s = robust_lqr(A, B, Q, R, D, 0.1, method="sdp")
    return s.K, s.cost


def robust_defaults_row(
    A: torch.Tensor, B: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, D: torch.Tensor, **_: torch.Tensor
) -> tuple[torch.Tensor]:
    layer = robust_program(N, M)[0]  # (not `layer, _ =`: `_` is the keyword arguments here)
    Xi, _ = layer(*robust_program_inputs(torch.cat([A, B], -1), D, Q, R))
    return (torch.linalg.solve(Xi[:, :N, :N], Xi[:, :N, N:]),)


def finite_horizon_row(horizon: int) -> Callable[..., tuple[torch.Tensor, torch.Tensor]]:
    def row(
        A: torch.Tensor,
        B: torch.Tensor,
        Q: torch.Tensor,
        R: torch.Tensor,
        x0: torch.Tensor,
        **_: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        s = finite_horizon_lqr(A, B, Q, R, x0, horizon)
        return s.states, s.actions

    return row


def mpc_pytorch_row(horizon: int) -> Callable[..., tuple[torch.Tensor, torch.Tensor]]:
    from mpc import mpc
    from mpc.mpc import LinDx, QuadCost

    def row(
        A: torch.Tensor,
        B: torch.Tensor,
        Q: torch.Tensor,
        R: torch.Tensor,
        x0: torch.Tensor,
        **_: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        C = 2 * torch.block_diag(Q, R).expand(horizon, BATCH, N + M, N + M)  # type: ignore[no-untyped-call]
        c = torch.zeros(horizon, BATCH, N + M, dtype=F64)
        F = torch.cat([A, B], -1).expand(horizon - 1, BATCH, N, N + M)
        solver = mpc.MPC(N, M, horizon, lqr_iter=1, exit_unconverged=False, backprop=True, verbose=-1)
        x, u, _ = solver(x0, QuadCost(C, c), LinDx(F))
        return x, u

    return row


def _robust_fwd_bwd(problem: dict[str, torch.Tensor], **options: Any) -> Callable[[], RobustLQRSolution]:
    """A closure: forward+backward of robust_lqr on `problem` (gradients to A_bar and D); returns
    the solution."""

    def run() -> RobustLQRSolution:
        A, D = problem["A_bar"].clone().requires_grad_(), problem["D"].clone().requires_grad_()
        s = robust_lqr(A, problem["B_bar"], problem["Q"], problem["R"], D, 0.1, **options)
        (s.K.sum() + s.W.sum() + s.cost.sum()).backward()  # type: ignore[no-untyped-call]
        return s

    return run


def _dare_fwd_bwd(problem: dict[str, torch.Tensor]) -> Callable[[], None]:
    def run() -> None:
        A = problem["A_bar"].clone().requires_grad_()
        s = dare_lqr(A, problem["B_bar"], problem["Q"], problem["R"], 0.1)
        (s.K.sum() + s.cost.sum()).backward()  # type: ignore[no-untyped-call]

    return run


def _counts(solution: RobustLQRSolution) -> str:
    regime = solution.regime
    return f"{int((regime == 1).sum())} / {int((regime == 2).sum())} / {int(solution.fell_back.sum())}"


def robust_rows(
    repeats: int, sizes: list[tuple[int, ...]], fit_iterations: int
) -> tuple[list[str], dict[str, dict[str, float | str]]]:
    """The robust layer's section: markdown rows and the record for table1.json."""
    record: dict[str, dict[str, float | str]]
    rows, record = [], {}
    batch = robust_problems.robust_batch(BATCH, seed=0)
    stepped = batch | {"A_bar": batch["A_bar"] * (1 + WARM_STEP)}
    # Any: mypy cannot tell that batch's keys (robust_lqr's tensors) leave method and warm_start alone.
    before = robust_lqr(**cast(dict[str, Any], batch), sigma=0.1)
    runs = {
        "kkt, cold": _robust_fwd_bwd(stepped),
        "kkt, warm-started": _robust_fwd_bwd(stepped, warm_start=before),
        "sdp": _robust_fwd_bwd(stepped, method="sdp"),
    }
    for name, run in runs.items():
        spent, dare = paired_seconds(run, _dare_fwd_bwd(stepped), repeats)
        solution = run()
        counts = _counts(solution) if name != "sdp" else "-"
        rows.append(
            f"| batch of {BATCH}, n = m = 3, D in [8, 20] | {name} | {spent:.4f} | {spent / dare:.1f} "
            f"| {counts} |"
        )
        record[f"batch {BATCH} {name}"] = {"seconds": spent, "dare_seconds": dare, "regimes": counts}
    for n, m in sizes:
        problem = {k: v[0] for k, v in robust_problems.robust_batch(1, seed=1, n=n, m=m).items()}
        run = _robust_fwd_bwd(problem)
        spent, dare = paired_seconds(run, _dare_fwd_bwd(problem), repeats)
        counts = _counts(run())
        rows.append(f"| one problem, n = {n}, m = {m} | kkt | {spent:.4f} | {spent / dare:.1f} | {counts} |")
        record[f"n={n} m={m} kkt"] = {"seconds": spent, "dare_seconds": dare, "regimes": counts}
    demonstrations = expert_demonstrations(random_system(10, 5))
    start = time.perf_counter()
    result = fit(FitSpec(layer="robust", iterations=fit_iterations), demonstrations)
    elapsed = time.perf_counter() - start
    rows.append(f"| robust fit, {fit_iterations} iterations, n = 10, m = 5 | kkt | {elapsed:.2f} | - | - |")
    record[f"fit {fit_iterations} iterations n=10 m=5"] = {
        "seconds": elapsed,
        "final_K_norm": float(result.K.norm()),
    }
    return rows, record


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as info:
            cpu = next(line.split(":", 1)[1].strip() for line in info if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} ({torch.get_num_threads()} threads)"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-defaults", action="store_true", help="skip the slow cvxpylayers-defaults row")
    parser.add_argument("--out", type=Path, help="also write table1.json, table1.md and table1.png here")
    parser.add_argument(
        "--sizes", default="10x5,20x10,20x20", help="single robust problems, n x m, comma-separated"
    )
    parser.add_argument("--fit-iterations", type=int, default=200)
    args = parser.parse_args(argv)
    sizes = [tuple(int(v) for v in size.split("x")) for size in args.sizes.split(",") if size]
    data = problems()
    rows: dict[str, tuple[float, float]] = {}

    def run(name: str, layer: Callable[..., tuple[torch.Tensor, ...]], repeats: int = args.repeats) -> None:
        rows[name] = measure(layer, data, repeats)
        print(f"  measured {name}", file=sys.stderr)

    run("dare_lqr", dare_row)
    run("lmi_lqr", lmi_row)
    run("robust_lqr", robust_row)
    run("robust_lqr, method=sdp", robust_sdp_row)
    if not args.skip_defaults:
        run("robust_lqr, cvxpylayers defaults (SCS, lsqr)", robust_defaults_row, repeats=1)
    for horizon in HORIZONS:
        run(f"finite_horizon_lqr T={horizon}", finite_horizon_row(horizon))
    mpc_dir = os.environ.get("MPC_PYTORCH_DIR")
    if mpc_dir:
        sys.path.insert(0, mpc_dir)
        for horizon in HORIZONS:
            run(f"mpc.pytorch T={horizon}", mpc_pytorch_row(horizon), repeats=3)

    dare = rows["dare_lqr"][1]
    ratios = {
        "lmi_lqr / dare_lqr": rows["lmi_lqr"][1] / dare,
        "robust_lqr / dare_lqr": rows["robust_lqr"][1] / dare,
        "robust_lqr, method=sdp / dare_lqr": rows["robust_lqr, method=sdp"][1] / dare,
    }
    for horizon in HORIZONS:
        ratios[f"finite_horizon_lqr T={horizon} / dare_lqr"] = (
            rows[f"finite_horizon_lqr T={horizon}"][1] / dare
        )
    if mpc_dir:
        for horizon in HORIZONS:
            ratios[f"mpc.pytorch T={horizon} / dare_lqr"] = rows[f"mpc.pytorch T={horizon}"][1] / dare
    if not args.skip_defaults:
        defaults = rows["robust_lqr, cvxpylayers defaults (SCS, lsqr)"]
        chosen = rows["robust_lqr, method=sdp"]
        ratios["robust_lqr SDP, defaults / chosen settings (forward)"] = defaults[0] / chosen[0]
        ratios["robust_lqr SDP, defaults / chosen settings (forward+backward)"] = defaults[1] / chosen[1]

    heading = f"Layers on a batch of {BATCH} problems, n = m = {N}; {date.today()}; {machine()}"
    lines = [heading, "", "| layer | forward (s) | forward+backward (s) |", "|---|---:|---:|"]
    lines += [f"| {name} | {forward:.4f} | {both:.4f} |" for name, (forward, both) in rows.items()]
    lines += ["", "| ratio (forward+backward) | value |", "|---|---:|"]
    lines += [f"| {name} | {value:.1f} |" for name, value in ratios.items()]
    robust, robust_record = robust_rows(args.repeats, sizes, args.fit_iterations)
    lines += [
        "",
        "The robust layer, forward+backward (regimes: elements in regime 1 / regime 2 / solved by the SDP)",
        "",
        "| problems | method | seconds | / dare_lqr | regimes |",
        "|---|---|---:|---:|---|",
        *robust,
    ]
    markdown = "\n".join(lines)
    print(markdown)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        record = {"machine": machine(), "date": str(date.today()), "batch": BATCH, "n": N, "m": M}
        record |= {"seconds": {name: {"forward": f, "forward_backward": b} for name, (f, b) in rows.items()}}
        record |= {"ratios": ratios, "robust": robust_record}
        (args.out / "table1.json").write_text(json.dumps(record, indent=1))
        (args.out / "table1.md").write_text(markdown + "\n")
        plot(rows, args.out / "table1.png")


def plot(rows: dict[str, tuple[float, float]], path: Path) -> None:
    """Forward and forward+backward seconds per layer, log scale."""
    figure, axis = plt.subplots(figsize=(8, 4.5))
    names = list(rows)
    positions = range(len(names))
    axis.barh([p - 0.2 for p in positions], [rows[n][0] for n in names], height=0.4, label="forward")
    axis.barh([p + 0.2 for p in positions], [rows[n][1] for n in names], height=0.4, label="forward+backward")
    axis.set_yticks(list(positions), names, fontsize=8)
    axis.set_xscale("log")
    axis.set_xlabel(f"seconds per batch of {BATCH}")
    axis.invert_yaxis()
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


if __name__ == "__main__":
    main()
