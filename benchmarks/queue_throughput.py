"""Queue throughput: N small fits queued at once (one batch), drained by W workers; fits per
minute, and whether any fit ran twice or any log line says the database was locked.

    .venv/bin/python -m benchmarks.queue_throughput --fits 500 --workers 1 2
    .venv/bin/python -m benchmarks.queue_throughput --fits 200 --workers 1 2 4 8 \
        --postgres-server postgresql+psycopg://postgres@127.0.0.1:5432/postgres

Each worker count gets a fresh service and database (a new SQLite file, or a new database on
the PostgreSQL server, dropped afterwards). A small fit: the dare layer learning
A_bar and B_bar of the n = 2, m = 1 expert from 16 demonstrations, 20 iterations.
"""

import argparse
import contextlib
import json
import os
import platform
import time

import httpx

from benchmarks.service import expert_dataset, running_service
from tests.postgres import scratch_database


def drain(postgres_server: str | None, workers: int, fits: int, iterations: int) -> dict:
    with contextlib.ExitStack() as stack:
        url = (
            stack.enter_context(scratch_database(postgres_server, "rlqr_bench")) if postgres_server else None
        )
        service = stack.enter_context(running_service(url, workers, RLQR_RATE_LIMIT="1000000/second"))
        http = httpx.Client(base_url=service.base_url, headers=service.headers, timeout=120)
        dataset = http.post("/v1/datasets", json=expert_dataset()).json()["id"]
        spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": iterations}
        start = time.perf_counter()
        batch = http.post("/v1/batches", json={"spec": spec, "sweep": {"seed": list(range(fits))}})
        batch.raise_for_status()
        while True:
            status = http.get(f"/v1/batches/{batch.json()['id']}").json()
            if status["counts"]["succeeded"] + status["counts"]["failed"] == fits:
                break
            time.sleep(0.25)
        elapsed = time.perf_counter() - start
        logs = service.log_text()
    return {
        "workers": workers,
        "fits": fits,
        "seconds": elapsed,
        "fits_per_minute": 60 * fits / elapsed,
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
    parser.add_argument("--postgres-server", help="a PostgreSQL server's URL (default: SQLite files)")
    args = parser.parse_args(argv)
    rows = []
    for workers in args.workers:
        rows.append(drain(args.postgres_server, workers, args.fits, args.iterations))
        print(f"  {workers} workers: {rows[-1]['seconds']:.1f} s", flush=True)
    database = "PostgreSQL" if args.postgres_server else "SQLite"
    print(
        f"\n{database}; machine: {platform.machine()}, {os.cpu_count()} cores; {args.fits} fits of "
        f"{args.iterations} iterations per run.\n"
    )
    columns = [
        "database",
        "workers",
        "fits",
        "seconds",
        "fits per minute",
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
            r["fits"],
            f"{r['seconds']:.1f}",
            f"{r['fits_per_minute']:.0f}",
            r["succeeded"],
            r["ran_more_than_once"],
            r["database_locked_in_logs"],
            r["errors_in_logs"],
        ]
        print("| " + " | ".join(map(str, cells)) + " |")


if __name__ == "__main__":
    main()
