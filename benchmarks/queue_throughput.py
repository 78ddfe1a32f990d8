"""Queue throughput: N small fits queued at once (one batch), drained by W workers; fits per
minute (from the batch's submission to its last fit's recorded end, and from the first claim to
the last end: the workers' throughput, without the wait for a worker's next look at the queue), and
whether any fit ran twice or any log line says the database was locked.

    .venv/bin/python -m benchmarks.queue_throughput --fits 500 --workers 1 2
    .venv/bin/python -m benchmarks.queue_throughput --fits 200 --workers 1 2 4 8 \
        --postgres-server postgresql+psycopg://postgres@127.0.0.1:5432/postgres
    .venv/bin/python -m benchmarks.queue_throughput --fits 64 --workers 1 --group-sizes 1 64 \
        --sweep learning-rates --iterations 30 --states 3 --inputs 2

Each run gets a fresh service and database (a new SQLite file, or a new database on the
PostgreSQL server, dropped afterwards). A small fit: the dare layer (or --layer robust)
learning A_bar and B_bar of the n = 2, m = 1 expert (--states, --inputs) from 16 demonstrations,
20 iterations. The batch sweeps seeds, or (--sweep learning-rates) 8 learning rates of Adam times N / 8 seeds.
--group-sizes: the workers' RLQR_GROUP_SIZE, the most fits of the batch one worker claims and
trains side by side (docs/queue.md, "Groups"); at 1 each fit is claimed alone, as fits
submitted one by one are. --alone: the same specs submitted one by one instead (a POST
/v1/fits each, as a user without batches would), each then claimed and trained alone.

    .venv/bin/python -m benchmarks.queue_throughput --fits 64 --workers 1 --alone --group-sizes 64 \
        --sweep learning-rates --iterations 30 --states 3 --inputs 2
"""

import argparse
import contextlib
import json
import os
import platform
import time
from datetime import datetime

import httpx

from benchmarks.service import expert_dataset, running_service
from tests.postgres import scratch_database

LEARNING_RATES = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)


def sweep_of(kind: str, fits: int) -> dict:
    if kind == "seeds":
        return {"seed": list(range(fits))}
    optimizers = [{"name": "adam", "lr": lr} for lr in LEARNING_RATES]
    return {"optimizer": optimizers, "seed": list(range(max(1, fits // len(optimizers))))}


def drain(
    postgres_server: str | None,
    workers: int,
    fits: int,
    iterations: int,
    layer: str = "dare",
    group_size: int = 16,
    sweep: str = "seeds",
    shape: tuple[int, int] = (2, 1),
    alone: bool = False,
) -> dict:
    with contextlib.ExitStack() as stack:
        url = (
            stack.enter_context(scratch_database(postgres_server, "rlqr_bench")) if postgres_server else None
        )
        settings = {"RLQR_RATE_LIMIT": "1000000/second", "RLQR_GROUP_SIZE": group_size}
        service = stack.enter_context(running_service(url, workers, **settings))
        http = httpx.Client(base_url=service.base_url, headers=service.headers, timeout=120)
        dataset = http.post("/v1/datasets", json=expert_dataset(n=shape[0], m=shape[1])).json()["id"]
        spec = {"dataset_id": dataset, "layer": layer, "learn": ["A_bar", "B_bar"], "iterations": iterations}
        points = sweep_of(sweep, fits)
        fits = len(points["seed"]) * len(points.get("optimizer", [None]))
        submitted = datetime.now().astimezone()
        if alone:
            specs = [
                spec | {"seed": seed} | ({"optimizer": optimizer} if optimizer else {})
                for optimizer in points.get("optimizer", [None])
                for seed in points["seed"]
            ]
            ids = []
            for one in specs:
                queued = http.post("/v1/fits", json=one)
                queued.raise_for_status()
                ids.append(queued.json()["id"])
        else:
            batch = http.post("/v1/batches", json={"spec": spec, "sweep": points})
            batch.raise_for_status()
        accepted = datetime.now().astimezone()
        while True:
            if alone:
                status = {"fits": [http.get(f"/v1/fits/{fit_id}").json() for fit_id in ids]}
                ended = sum(fit["state"] in ("succeeded", "failed") for fit in status["fits"])
                status["counts"] = {"succeeded": sum(fit["state"] == "succeeded" for fit in status["fits"])}
            else:
                status = http.get(f"/v1/batches/{batch.json()['id']}").json()
                ended = status["counts"]["succeeded"] + status["counts"]["failed"]
            if ended == fits:
                break
            time.sleep(0.25)
        logs = service.log_text()
    started = min(datetime.fromisoformat(fit["started_at"]) for fit in status["fits"])
    finished = max(datetime.fromisoformat(fit["finished_at"]) for fit in status["fits"])
    # To the last fit's end as its worker recorded it (the same machine's clock), not to this
    # script's next look, which would add up to a poll's 0.25 s to every run.
    elapsed = (finished - submitted).total_seconds()
    busy = (finished - started).total_seconds()
    return {
        "workers": workers,
        "layer": layer,
        "group_size": "alone" if alone else group_size,
        "fits": fits,
        "seconds": elapsed,
        "fits_per_minute": 60 * fits / elapsed,
        "busy_seconds": busy,
        "busy_fits_per_minute": 60 * fits / busy,
        "post_seconds": (accepted - submitted).total_seconds(),
        "to_first_claim_seconds": (started - submitted).total_seconds(),
        "succeeded": status["counts"]["succeeded"],
        "ran_more_than_once": sum(fit["attempts"] != 1 for fit in status["fits"]),
        "database_locked_in_logs": logs.count("database is locked"),
        "errors_in_logs": sum(
            json.loads(line)["level"] == "ERROR" for line in logs.splitlines() if line.startswith("{")
        ),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--fits", type=int, default=500)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--layer", choices=["dare", "robust"], default="dare")
    parser.add_argument("--group-sizes", type=int, nargs="+", default=[16], help="RLQR_GROUP_SIZE")
    parser.add_argument("--sweep", choices=["seeds", "learning-rates"], default="seeds")
    parser.add_argument("--states", type=int, default=2, help="the expert's n")
    parser.add_argument("--inputs", type=int, default=1, help="the expert's m")
    parser.add_argument("--postgres-server", help="a PostgreSQL server's URL (default: SQLite files)")
    parser.add_argument("--alone", action="store_true", help="also the specs submitted one by one")
    args = parser.parse_args(argv)
    rows = []
    # (group size, alone): the specs submitted one by one first where asked, then the batch.
    runs = [(max(args.group_sizes), True)] * args.alone + [(size, False) for size in args.group_sizes]
    for workers in args.workers:
        for group_size, alone in runs:
            shape = (args.states, args.inputs)
            rows.append(
                drain(
                    args.postgres_server,
                    workers,
                    args.fits,
                    args.iterations,
                    args.layer,
                    group_size,
                    args.sweep,
                    shape,
                    alone,
                )
            )
            how = "submitted one by one" if alone else f"groups of {group_size}"
            print(f"  {workers} workers, {how}: {rows[-1]['seconds']:.1f} s", flush=True)
    database = "PostgreSQL" if args.postgres_server else "SQLite"
    print(
        f"\n{database}; machine: {platform.machine()}, {os.cpu_count()} cores; {rows[0]['fits']}"
        f" {args.layer} fits of {args.iterations} iterations per run, a sweep of {args.sweep}.\n"
    )
    columns = [
        "database",
        "workers",
        "group size",
        "fits",
        "seconds",
        "fits per minute",
        "first claim to last end (s)",
        "fits per minute of that",
        "POST (s)",
        "submission to first claim (s)",
        "succeeded",
        "ran twice",
        "'database is locked'",
        "errors logged",
    ]
    print("| " + " | ".join(columns) + " |")
    print("|---" + "|---:" * (len(columns) - 1) + "|")
    for r in rows:
        cells = [
            database,
            r["workers"],
            r["group_size"],
            r["fits"],
            f"{r['seconds']:.1f}",
            f"{r['fits_per_minute']:.0f}",
            f"{r['busy_seconds']:.2f}",
            f"{r['busy_fits_per_minute']:.0f}",
            f"{r['post_seconds']:.2f}",
            f"{r['to_first_claim_seconds']:.2f}",
            r["succeeded"],
            r["ran_more_than_once"],
            r["database_locked_in_logs"],
            r["errors_in_logs"],
        ]
        print("| " + " | ".join(map(str, cells)) + " |")


if __name__ == "__main__":
    main()
