"""The paper's low-data claim tried on textbook systems: does the robust layer pay when data are few?

    rlqr experiment low-data --out results/low-data [--jobs 2]

Per system, per number of demonstrations (2, 4, 8, 16, 32 of 30 steps by default) and seed: the
LQR expert's demonstrations with action noise (`systems.expert_demonstrations`), one fit with the
minimal robust spec, and one with `learn: ["Q", "R"]` (the imitating gain with a guarantee: the
identified model and its confidence set fixed, the cost weights learned). Every candidate of the
first fit (learned, behaviour cloning, the identified model's LQR gain, the confidence set's
robust gain) and the second fit's gain (`certified_imitation`) are judged on the true system:

- the stationary cost relative to the expert's (Q = R = I, unit noise), and stability;
- the share of 200 models stabilised in the +-10 % and +-20 % entrywise families around the true
  (A, B) (uniform on the box; the expert's own share beside them, for scale);
- the certified cost on the data's 95 % confidence set (none: no certificate);
- whether the recommended gain was the best on the true system, and within 10 % of it.
"""

import argparse
import concurrent.futures
import contextlib
import json
import math
import multiprocessing
import time
from pathlib import Path
from typing import Any

import torch

from robustlqr import F64
from robustlqr.assessment import spectral_radius, stationary_cost
from robustlqr.experiments.systems import (
    TextbookSystem,
    batch_reactor,
    cart_pole,
    dc_motor,
    double_integrator,
    expert_demonstrations,
    mass_spring_chain,
)
from robustlqr.imitation import FitSpec, fit

COUNTS = (2, 4, 8, 16, 32)
FAMILIES = (0.1, 0.2)
FAMILY_DRAWS = 200
CANDIDATES = ("learned", "behaviour_cloning", "identified_lqr", "set_robust", "certified_imitation")
WITHIN = 0.10  # "within 10 % of the best candidate's true cost"


def systems() -> list[TextbookSystem]:
    return [double_integrator(), dc_motor(), cart_pole(), batch_reactor(), mass_spring_chain()]


def family_stability(system: TextbookSystem, K: torch.Tensor, fraction: float, seed: int) -> float:
    """The share of FAMILY_DRAWS models with every entry of [A, B] uniform within +-fraction of the
    true one that u = K x stabilises (the same draws for every gain: the generator is seeded)."""
    generator = torch.Generator().manual_seed(seed)
    X = torch.cat([system.A, system.B], -1)
    noise = 2 * torch.rand(FAMILY_DRAWS, *X.shape, dtype=F64, generator=generator) - 1
    models = X + fraction * X.abs() * noise
    radii = spectral_radius(models[..., : system.n], models[..., system.n :], K)
    return float((radii < 1).double().mean())


def judge(system: TextbookSystem, K: torch.Tensor | None, expert_cost: float) -> dict[str, Any]:
    if K is None:
        return {"cost_ratio": None, "stable": None}
    eye_n, eye_m = torch.eye(system.n, dtype=F64), torch.eye(system.m, dtype=F64)
    cost = float(stationary_cost(system.A, system.B, K, eye_n, eye_m, 1.0))
    judged = {
        "cost_ratio": cost / expert_cost if math.isfinite(cost) else None,
        "stable": math.isfinite(cost),
    }
    for fraction in FAMILIES:
        judged[f"stable_{fraction:g}"] = family_stability(system, K, fraction, seed=7)
    return judged


def one_case(
    system: TextbookSystem, count: int, horizon: int, seed: int, iterations: int | None
) -> dict[str, Any]:
    """Both fits on one draw of demonstrations, every candidate judged on the truth."""
    trajectories = expert_demonstrations(system, count=count, horizon=horizon, seed=seed)
    extra: dict[str, Any] = {"iterations": iterations} if iterations is not None else {}
    start = time.perf_counter()
    row: dict[str, Any] = {"system": system.name, "count": count, "seed": seed}
    # A failed fit is a result too: recorded, not hidden.
    try:
        robust = fit(FitSpec.model_validate({"layer": "robust"} | extra), trajectories)
    except Exception as error:
        return row | {"error": f"{type(error).__name__}: {error}", "seconds": time.perf_counter() - start}
    robust_seconds = time.perf_counter() - start
    K_expert = system.expert_gain()
    expert_cost = system.cost(K_expert)
    gains = {c.name: c for c in robust.robustness.candidates}
    judged: dict[str, dict[str, Any]] = {}
    try:
        weights_only = {"layer": "robust", "learn": ["Q", "R"]} | extra
        guaranteed = fit(FitSpec.model_validate(weights_only), trajectories)
        gains["certified_imitation"] = guaranteed.robustness.candidate("learned")
    except Exception as error:
        judged["certified_imitation"] = judge(system, None, expert_cost) | {
            "error": f"{type(error).__name__}: {error}",
            **dict.fromkeys(("certified_cost", "action_error", "set_stable_fraction", "set_cost_quantiles")),
        }
    for name, candidate in gains.items():
        judged[name] = judge(system, candidate.K, expert_cost) | {
            "certified_cost": candidate.certified_worst_case_cost,
            "action_error": candidate.action_error,
            "set_stable_fraction": candidate.stable_fraction,
            "set_cost_quantiles": candidate.cost_quantiles,
        }
    judged["expert"] = judge(system, K_expert, expert_cost)
    recommended = robust.robustness.recommended
    costs = {
        name: j["cost_ratio"]
        for name, j in judged.items()
        if name in CANDIDATES and j["cost_ratio"] is not None
    }
    best = min(costs.values()) if costs else None
    mine = judged[recommended]["cost_ratio"]
    return row | {
        "seconds": time.perf_counter() - start,
        "robust_fit_seconds": robust_seconds,
        "recommended": recommended,
        "recommendation_reason": robust.robustness.recommendation_reason,
        "left_out": robust.robustness.left_out,
        "held_out": robust.action_error_on != "training",
        "largest_certifiable_confidence": robust.robustness.largest_certifiable_confidence,
        "recommended_is_best": mine is not None and best is not None and mine <= best * (1 + 1e-9),
        "recommended_within": mine is not None and best is not None and mine <= best * (1 + WITHIN),
        "shrink": robust.D_shrink_factor,
        "candidates": judged,
        "warnings": sorted({w.code for w in robust.warnings}),
    }


def summary(rows: list[dict[str, Any]]) -> str:
    """Per system and count: the median true cost ratio and the share stable on the truth, on
    the +-10 % and +-20 % families, and certified on the confidence set, per candidate; and how
    often the recommended gain was the best (within 10 %)."""
    lines = [
        "| system | demos | " + " | ".join(CANDIDATES) + " | expert | recommended best (within 10 %) |",
        "|---|---:|" + "---|" * (len(CANDIDATES) + 1) + "---:|",
    ]
    keys = list(dict.fromkeys((r["system"], r["count"]) for r in rows))
    for system, count in keys:
        cell_rows = [r for r in rows if r["system"] == system and r["count"] == count and "error" not in r]
        failed = sum(1 for r in rows if r["system"] == system and r["count"] == count and "error" in r)
        cells = []
        for name in (*CANDIDATES, "expert"):
            judged = [r["candidates"][name] for r in cell_rows]
            cells.append(_cell(judged))
        best = sum(r["recommended_is_best"] for r in cell_rows)
        within = sum(r["recommended_within"] for r in cell_rows)
        tail = f"{best}/{len(cell_rows)} ({within}/{len(cell_rows)})" + (
            f", {failed} failed" if failed else ""
        )
        lines.append(f"| {system} | {count} | " + " | ".join(cells) + f" | {tail} |")
    return "\n".join(lines)


def _cell(judged: list[dict[str, Any]]) -> str:
    """median cost ratio; stable on truth / +-10 % / +-20 % (mean shares); certified share."""
    if not judged:
        return ""
    ratios = sorted(j["cost_ratio"] if j["cost_ratio"] is not None else math.inf for j in judged)
    median = ratios[len(ratios) // 2]
    stable = sum(bool(j["stable"]) for j in judged) / len(judged)
    families = [sum(j.get(f"stable_{f:g}") or 0.0 for j in judged) / len(judged) for f in FAMILIES]
    shown = f"{median:.3f}" if math.isfinite(median) else "unstable"
    cell = f"{shown}; {stable:.0%} / {families[0]:.0%} / {families[1]:.0%}"
    if "certified_cost" not in judged[0]:  # the expert: a reference, not a candidate of the fit
        return cell
    certified = sum(j["certified_cost"] is not None for j in judged) / len(judged)
    return f"{cell}; cert {certified:.0%}"


def plot(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """Per system: each candidate's median true cost ratio against the number of demonstrations,
    and its mean share of the +-10 % family stabilised."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for system in dict.fromkeys(r["system"] for r in rows):
        mine = [r for r in rows if r["system"] == system and "error" not in r]
        counts = sorted({r["count"] for r in mine})
        figure, (costs, families) = plt.subplots(1, 2, figsize=(10, 3.8))
        for name in (*CANDIDATES, "expert"):
            medians, shares = [], []
            for count in counts:
                judged = [r["candidates"][name] for r in mine if r["count"] == count]
                ratios = sorted(j["cost_ratio"] if j["cost_ratio"] is not None else math.inf for j in judged)
                medians.append(ratios[len(ratios) // 2])
                shares.append(sum(j["stable_0.1"] or 0.0 for j in judged) / len(judged))
            if name != "expert":
                costs.plot(
                    counts, [m if math.isfinite(m) else float("nan") for m in medians], "o-", label=name
                )
            families.plot(counts, shares, "o-" if name != "expert" else "k--", label=name)
        costs.set(xscale="log", yscale="log", xlabel="demonstrations", ylabel="true cost / expert's (median)")
        families.set(xscale="log", xlabel="demonstrations", ylabel="share of the +-10 % family stabilised")
        for axes in (costs, families):
            axes.set_xticks(counts, [str(c) for c in counts], minor=False)
            axes.minorticks_off()
        costs.set_title(system)
        families.legend(fontsize=7)
        figure.tight_layout()
        path = out / f"low_data_{system.replace(' ', '_').replace('(', '').replace(')', '')}.png"
        figure.savefig(path, dpi=110)
        plt.close(figure)
        paths.append(path)
    return paths


def _run(args: tuple[TextbookSystem, int, int, int, int | None]) -> dict[str, Any]:
    torch.set_num_threads(1)
    return one_case(*args)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--systems", nargs="*", help="names (default: all five)")
    parser.add_argument("--counts", nargs="*", type=int, default=list(COUNTS))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=0, help="the first of the seeds")
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--iterations", type=int, help="override the specs' iterations")
    parser.add_argument("--jobs", type=int, default=1, help="processes running cases side by side")
    parser.add_argument("--out", type=Path, default=Path("results/low-data"))
    parser.add_argument("--from-rows", type=Path, help="a run's rows.jsonl: only write its table and plots")
    args = parser.parse_args(argv)
    if args.from_rows:
        rows = [json.loads(line) for line in args.from_rows.read_text().splitlines() if line]
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "low_data.md").write_text(summary(rows) + "\n")
        plot(rows, args.out)
        print(summary(rows))
        return
    chosen = [s for s in systems() if not args.systems or s.name in args.systems]
    # Seed by seed, so that a run stopped early has every system and count (rows.jsonl).
    cases = [
        (system, count, args.horizon, seed, args.iterations)
        for seed in range(args.first_seed, args.first_seed + args.seeds)
        for system in chosen
        for count in args.counts
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = []
    progress = args.out / "rows.jsonl"
    progress.write_text("")
    with contextlib.ExitStack() as stack:
        if args.jobs > 1:
            context = multiprocessing.get_context("spawn")
            pool = stack.enter_context(concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=context))
            results = pool.map(_run, cases)
        else:
            results = map(_run, cases)
        for row in results:
            rows.append(row)
            with progress.open("a") as lines:
                lines.write(json.dumps(row) + "\n")
            print(json.dumps({k: v for k, v in row.items() if k != "candidates"}), flush=True)
    elapsed = time.perf_counter() - start
    (args.out / "low_data.json").write_text(json.dumps({"seconds": elapsed, "rows": rows}, indent=1))
    table = summary(rows)
    (args.out / "low_data.md").write_text(table + "\n")
    plot(rows, args.out)
    print("\n" + table)
    print(f"\n{len(rows)} cases, {elapsed:.0f} s; wrote low_data.json and low_data.md to {args.out}")


if __name__ == "__main__":
    main()
