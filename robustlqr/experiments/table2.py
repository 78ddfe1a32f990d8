"""The paper's Table 2: imitation of a robust expert, two scenarios, three learners.

    rlqr experiment table2 --seeds 10 --out results/table2

Per seed: a synthetic expert (`synthetic_expert(3, 3, seed)`: A_bar* of spectral radius 0.9,
B_bar* Gaussian, diagonal D* uniform in [8, 20], sigma = 0.1, Q = R = I, K* from the robust
layer), 128 demonstrations of horizon 20 (each on its own model from the set, with noise), 32 of
them held out for validation.

- S1: A_bar, B_bar known; the robust learner learns a diagonal D (start 50 I). The finite-horizon
  (mpc.pytorch-style, horizon 20) and LMI-LQR learners have nothing to learn: their gains are
  the nominal solutions, as in the paper.
- S2: D known; every learner learns A_bar, B_bar from the same seeded random stable start.

All fits: the paper's trajectory loss, RMSprop (lr 0.01, momentum 0.5), minibatch 16,
--iterations (200). Measures of each gain on the true system: the validation cost
(`robustlqr.imitation.validation_cost`: horizon 50, 200 runs, each with its own model drawn from
the set, x_0 ~ N(0, I) and noise, the same draws for every gain) and the certified worst-case
stationary cost over the true set (`robustlqr.assessment.worst_case_bound`).
"""

import argparse
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from robustlqr.assessment import worst_case_bound  # noqa: E402
from robustlqr.imitation import (  # noqa: E402
    FitSpec,
    UncertainSystem,
    demonstrations,
    fit,
    synthetic_expert,
    validation_cost,
)
from robustlqr.imitation.spec import Value  # noqa: E402
from robustlqr.params import ParameterName  # noqa: E402

LEARNERS = {
    "finite_horizon": "finite-horizon LQR (mpc.pytorch-style)",
    "lmi": "LMI-LQR",
    "robust": "LMI-Robust-LQR",
}
PAPER = {
    "S1": {"finite_horizon": "44.1 ± 1.6", "lmi": "41.2 ± 1.4", "robust": "10.9 ± 0.5"},
    "S2": {"finite_horizon": "124.5 ± 10.2", "lmi": "67.4 ± 18.7", "robust": "11.8 ± 2.3"},
}
HORIZON = 20
INITIAL_D_SCALE = 50.0
INITIAL_SPECTRAL_RADIUS = 0.8


def specs(scenario: str, layer: str, system: UncertainSystem, seed: int, iterations: int) -> FitSpec:
    as_list: dict[ParameterName, Any] = {
        "A_bar": system.A_bar,
        "B_bar": system.B_bar,
        "D": system.D,
        "Q": system.Q,
        "R": system.R,
    }
    as_list = {name: value.tolist() for name, value in as_list.items()}
    common: dict[str, Any] = {
        "layer": layer,
        "loss": "trajectory",
        "optimizer": {"name": "rmsprop", "lr": 0.01, "momentum": 0.5},
        "iterations": iterations,
        "seed": seed,
        "validation_fraction": 0.25,
        "D_structure": "diagonal",
    }
    common |= {"horizon": HORIZON} if layer == "finite_horizon" else {}
    if scenario == "S1":
        known: dict[ParameterName, Value] = {k: as_list[k] for k in ("A_bar", "B_bar", "Q", "R")}
        if layer == "robust":
            n, m = system.B_bar.shape
            init: dict[ParameterName, Value] = {
                "D": (INITIAL_D_SCALE * torch.eye(n + m, dtype=torch.float64)).tolist()
            }
            return FitSpec(**common, learn=["D"], known=known | {"sigma": system.sigma}, init=init)
        return FitSpec(**common, learn=[], known=known)
    known = {k: as_list[k] for k in ("Q", "R")} | {"D": as_list["D"], "sigma": system.sigma}
    if layer != "robust":
        known.pop("D")
    return FitSpec(**common, learn=["A_bar", "B_bar"], known=known, init=random_stable_start(system, seed))


def random_stable_start(system: UncertainSystem, seed: int) -> dict[ParameterName, Value]:
    """The paper's S2 start: A_bar Gaussian scaled to spectral radius 0.8, B_bar Gaussian /
    sqrt(n), seeded (not the identified model, which would start the learners at the answer)."""
    n, m = system.B_bar.shape
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(n, n, dtype=torch.float64, generator=g)
    A = INITIAL_SPECTRAL_RADIUS * A / torch.linalg.eigvals(A).abs().max()
    B = torch.randn(n, m, dtype=torch.float64, generator=g) / math.sqrt(n)
    return {"A_bar": A.tolist(), "B_bar": B.tolist()}


def run_seed(seed: int, iterations: int) -> dict[str, Any]:
    system = synthetic_expert(3, 3, seed=seed)
    assert system.K is not None  # synthetic_expert's system always has the expert's gain
    trajectories = demonstrations(system, 128, HORIZON, torch.Generator().manual_seed(seed))
    row: dict[str, Any] = {
        "seed": seed,
        "expert": {
            "validation_cost": validation_cost(system.K, system),
            "worst_case_bound": _bound(system.K, system),
            "system": system.as_dict(),
        },
    }
    for scenario in ("S1", "S2"):
        row[scenario] = {}
        for layer in LEARNERS:
            start = time.perf_counter()
            try:
                result = fit(
                    specs(scenario, layer, system, seed, iterations), trajectories, ground_truth=system
                )
            except Exception as error:  # a failed fit is a result too: recorded, not hidden
                row[scenario][layer] = {"error": str(error), "seconds": time.perf_counter() - start}
                continue
            row[scenario][layer] = {
                "validation_cost": result.validation_cost,
                "worst_case_bound": _bound(result.K, system),
                "K_distance": float((result.K - system.K).norm() / system.K.norm()),
                "spectral_radius": result.spectral_radius,
                "seconds": time.perf_counter() - start,
                "history": [h.as_dict() for h in result.history],
                "K": result.K.tolist(),
            }
    return row


def _bound(K: torch.Tensor, system: UncertainSystem) -> float:
    return float(worst_case_bound(system.A_bar, system.B_bar, K, system.Q, system.R, system.D, system.sigma))


def _mean_std(values: list[float]) -> str:
    """mean ± std of the finite values, and how many were infinite (no certificate)."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    infinite = len([v for v in values if v is not None]) - len(finite)
    text = "n/a"
    if finite:
        std = statistics.stdev(finite) if len(finite) > 1 else 0.0
        text = f"{statistics.mean(finite):.2f} ± {std:.2f}"
    return text + (f" ({infinite} × inf)" if infinite else "")


def table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| scenario | learner | validation cost (here) | paper | certified worst-case cost"
        " | worst-case cost / expert's (median, max) | K distance to K* | failed fits |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for scenario in ("S1", "S2"):
        for layer, name in LEARNERS.items():
            pairs = [
                (row[scenario][layer], row["expert"]) for row in rows if "error" not in row[scenario][layer]
            ]
            ok = [run for run, _ in pairs]
            cells = [
                _mean_std([r[key] for r in ok])
                for key in ("validation_cost", "worst_case_bound", "K_distance")
            ]
            ratios = sorted(run["worst_case_bound"] / expert["worst_case_bound"] for run, expert in pairs)
            ratio = f"{statistics.median(ratios):.3f}, {ratios[-1]:.3g}" if ratios else "n/a"
            failed = len(rows) - len(ok)
            paper = PAPER[scenario][layer]
            row = [scenario, name, cells[0], paper, cells[1], ratio, cells[2], str(failed)]
            lines.append("| " + " | ".join(row) + " |")
        expert = [
            _mean_std([row["expert"][key] for row in rows]) for key in ("validation_cost", "worst_case_bound")
        ]
        lines.append(f"| {scenario} | expert (floor) | {expert[0]} | | {expert[1]} | 1 | 0 | |")
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], out: Path) -> list[str]:
    """Loss curves per run (imitation loss and model losses), one figure per scenario."""
    written = []
    for scenario, model_keys in (("S1", ("D", "K")), ("S2", ("A_bar", "B_bar", "K"))):
        learners = [layer for layer in LEARNERS if any(row[scenario][layer].get("history") for row in rows)]
        if not learners:
            continue
        figure, axes = plt.subplots(
            1 + len(model_keys),
            len(learners),
            figsize=(4 * len(learners), 3 * (1 + len(model_keys))),
            squeeze=False,
        )
        for column, layer in enumerate(learners):
            for row in rows:
                history = row[scenario][layer].get("history") or []
                iterations = [h["iteration"] for h in history]
                axes[0][column].plot(iterations, [h["train_loss"] for h in history], linewidth=0.8)
                for k, key in enumerate(model_keys, start=1):
                    axes[k][column].plot(
                        iterations, [h["model_losses"].get(key) for h in history], linewidth=0.8
                    )
            axes[0][column].set_title(f"{scenario}: {LEARNERS[layer]}", fontsize=9)
            axes[0][column].set_ylabel("imitation loss")
            axes[0][column].set_yscale("log")
            for k, key in enumerate(model_keys, start=1):
                axes[k][column].set_ylabel(f"model loss {key}")
            axes[-1][column].set_xlabel("iteration")
        figure.tight_layout()
        path = out / f"table2_{scenario}_losses.png"
        figure.savefig(path, dpi=110)
        plt.close(figure)
        written.append(path.name)
    return written


def report(directory: Path) -> str:
    """The markdown table again from a run's JSON (for a changed table, without re-running)."""
    record = json.loads((directory / "table2.json").read_text(), parse_constant=float)
    runs = json.loads(json.dumps(record["runs"]), object_hook=_floats_back)
    return table(runs)


def _floats_back(mapping: dict[str, Any]) -> dict[str, Any]:
    return {k: float(v) if v in ("inf", "-inf", "nan") else v for k, v in mapping.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path("results/table2"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = []
    for seed in range(args.seeds):
        rows.append(run_seed(seed, args.iterations))
        print(f"  seed {seed} done ({time.perf_counter() - start:.0f} s)", flush=True)
    markdown = table(rows)
    elapsed = time.perf_counter() - start
    (args.out / "table2.json").write_text(
        json.dumps(
            {"seeds": args.seeds, "iterations": args.iterations, "seconds": elapsed, "runs": rows}, indent=1
        )
    )
    (args.out / "table2.md").write_text(markdown + "\n")
    plots = plot(rows, args.out)
    print(markdown)
    written = ", ".join(["table2.json", "table2.md", *plots])
    print(
        f"\n{args.seeds} seeds, {args.iterations} iterations, {elapsed:.0f} s; wrote {written} to {args.out}"
    )


if __name__ == "__main__":
    main()
