"""Load: latency (p50 / p99) and throughput of three requests at 1, 10 and 50 concurrent
clients, against `rlqr serve` (uvicorn) on a SQLite file while two workers run fits.

    .venv/bin/python -m benchmarks.load [--seconds 10] [--clients 1 10 50]

The clients are coroutines in one asyncio process on the same machine, sharing its cores with
the service: aiohttp, since it costs the clients about a fifth of the CPU per request that
httpx does (0.27 against 1.25 ms measured here), and what the clients spend is taken from the
service and adds to the latency they see. Latency is the clients' (send to last byte); "in the
API" is the server's own time per request, from its access log (from the first byte in to the
response sent). The tenant's rate limit is lifted for the run (RLQR_RATE_LIMIT), since the
point is the service's own capacity.
"""

import argparse
import asyncio
import json
import os
import platform
import statistics
import time

import aiohttp
import httpx

from benchmarks.service import expert_dataset, running_service


async def hammer(base_url: str, headers: dict, request, clients: int, seconds: float):
    """`clients` clients sending `request(http)` back to back for `seconds`: latencies in ms,
    error count, wall time."""
    latencies, errors = [], 0
    deadline = time.perf_counter() + seconds
    options = {"connector": aiohttp.TCPConnector(limit=clients), "timeout": aiohttp.ClientTimeout(total=60)}
    async with aiohttp.ClientSession(base_url, headers=headers, **options) as http:

        async def one_client():
            nonlocal errors
            while time.perf_counter() < deadline:
                start = time.perf_counter()
                try:
                    async with request(http) as response:
                        await response.read()
                        failed = response.status >= 400
                except aiohttp.ClientError:
                    failed = True
                latencies.append(1000 * (time.perf_counter() - start))
                errors += failed

        start = time.perf_counter()
        await asyncio.gather(*(one_client() for _ in range(clients)))
        return latencies, errors, time.perf_counter() - start


def server_durations(access_log, offset: int) -> list[float]:
    """The API's own time per request (its access lines' duration_ms) since `offset` bytes."""
    with open(access_log) as log:
        log.seek(offset)
        lines = [json.loads(line) for line in log if '"rlqr.access"' in line]
    return [line["duration_ms"] for line in lines]


def percentile(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100, method="inclusive")[q - 1] if len(values) > 1 else values[0]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 10, 50])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--processes", type=int, default=1, help="API processes (rlqr serve --processes)")
    args = parser.parse_args(argv)
    with running_service(None, args.workers, args.processes, RLQR_RATE_LIMIT="1000000/second") as service:
        http = httpx.Client(base_url=service.base_url, headers=service.headers, timeout=60)
        dataset = http.post("/v1/datasets", json=expert_dataset()).json()["id"]
        small = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
        done = http.post("/v1/fits", json=small | {"priority": 100}).json()["id"]
        while http.get(f"/v1/fits/{done}").json()["state"] != "succeeded":
            time.sleep(0.2)
        # Work for the workers during the whole run: long fits, ahead of the posted ones.
        background = {
            "spec": small | {"iterations": 3000, "priority": 50},
            "sweep": {"seed": list(range(50))},
        }
        http.post("/v1/batches", json=background).raise_for_status()
        requests = {
            "GET /v1/fits/{id}/controller": lambda c: c.get(f"/v1/fits/{done}/controller"),
            "GET /v1/fits": lambda c: c.get("/v1/fits"),
            "POST /v1/fits": lambda c: c.post("/v1/fits", json=small | {"priority": -100}),
        }
        rows = []
        access_log = service.logs / "api.log"
        for name, request in requests.items():
            for clients in args.clients:
                logged_before = access_log.stat().st_size
                latencies, errors, elapsed = asyncio.run(
                    hammer(service.base_url, service.headers, request, clients, args.seconds)
                )
                inside = server_durations(access_log, logged_before)
                rows.append(
                    (
                        name,
                        clients,
                        len(latencies),
                        errors,
                        len(latencies) / elapsed,
                        percentile(latencies, 50),
                        percentile(latencies, 99),
                        percentile(inside, 50),
                        percentile(inside, 99),
                    )
                )
                print(f"  {name} x {clients}: {len(latencies)} requests", flush=True)
        running = http.get("/v1/fits", params={"state": "running"}).json()["items"]
        locked = service.log_text().count("database is locked")
    print(
        f"\nMachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"{args.processes} API process(es), {args.workers} workers running fits throughout "
        f"({len(running)} running at the end); "
        f"{args.seconds:.0f} s per row.\n"
    )
    print(
        "| request | clients | requests | errors | throughput (req/s) | p50 (ms) | p99 (ms) "
        "| in the API: p50 (ms) | p99 (ms) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, clients, count, errors, rate, *times in rows:
        print(
            f"| `{name}` | {clients} | {count} | {errors} | {rate:.0f} | "
            + " | ".join(f"{t:.1f}" for t in times)
            + " |"
        )
    print(f"\n'database is locked' in the logs: {locked} times")


if __name__ == "__main__":
    main()
