"""A batched fit against itself alone: a 64-fit sweep (8 learning rates of Adam x 8 seeds,
n = 3, m = 2, 30 iterations, the queue benchmark's expert), each fit alone (`fit`) and the 64 as
one group (`fit_group`), compared with `==` on the gain, every iteration's losses, the best
iteration, the certificate, every candidate's figures and the warnings; and the time of each.

    .venv/bin/python -m benchmarks.batch_equality --layers dare robust
"""

import argparse
import os
import platform
import time

import torch

from robustlqr.imitation import FitOutcome, FitSpec, demonstrations, fit, fit_group, synthetic_expert

LEARNING_RATES = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)


def identical(alone: FitOutcome, grouped: FitOutcome) -> bool:
    return (
        torch.equal(alone.K, grouped.K)
        and [h.as_dict() for h in alone.history] == [h.as_dict() for h in grouped.history]
        and alone.best_iteration == grouped.best_iteration
        and alone.worst_case_cost == grouped.worst_case_cost
        and alone.robustness.as_dict() == grouped.robustness.as_dict()
        and [w.as_dict() for w in alone.warnings] == [w.as_dict() for w in grouped.warnings]
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--layers", nargs="+", choices=["dare", "robust", "lmi"], default=["dare", "robust"])
    parser.add_argument("--iterations", type=int, default=30)
    args = parser.parse_args(argv)
    system = synthetic_expert(3, 2, seed=3, D_range=(20.0, 40.0))
    trajectories = demonstrations(system, 16, 10, torch.Generator().manual_seed(0))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores\n")
    print("| layer | fits | identical | alone (s) | grouped (s) | alone against grouped |")
    print("|---|---:|---:|---:|---:|---:|")
    for layer in args.layers:
        specs = [
            FitSpec(
                layer=layer,
                learn=["A_bar", "B_bar"],
                iterations=args.iterations,
                seed=seed,
                optimizer={"name": "adam", "lr": lr},
            )
            for lr in LEARNING_RATES
            for seed in range(8)
        ]
        started = time.perf_counter()
        alone = [fit(spec, trajectories, ground_truth=system) for spec in specs]
        alone_seconds = time.perf_counter() - started
        started = time.perf_counter()
        grouped = fit_group(specs, trajectories, ground_truth=system)
        grouped_seconds = time.perf_counter() - started
        same = sum(isinstance(g, FitOutcome) and identical(a, g) for a, g in zip(alone, grouped, strict=True))
        print(
            f"| {layer} | {len(specs)} | {same} | {alone_seconds:.1f} | {grouped_seconds:.1f} |"
            f" {alone_seconds / grouped_seconds:.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
