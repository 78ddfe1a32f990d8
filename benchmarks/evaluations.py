"""Evaluations beside other requests: one tenant's latency (p50 / p99 of GET /v1/datasets/{id})
while 0 or 4 clients of another tenant post certificate evaluations (n = 20, m = 10, with D:
seconds of solver time each) back to back; the evaluations in a thread of the API process
(RLQR_EVALUATION_PROCESSES=0) and in a process of their own (1, the default).

    .venv/bin/python -m benchmarks.evaluations [--seconds 20]
"""

import argparse
import asyncio
import os
import platform
import statistics
import tempfile
import time

import aiohttp
import httpx
import torch

from app.core.security import create_key
from app.db import Database
from benchmarks.service import running_service
from robustlqr.imitation import synthetic_expert

ONE_STEP = {"name": "d", "trajectories": [{"states": [[0.0], [1.0]], "actions": [[0.5]]}]}


def evaluation_body() -> dict:
    expert = synthetic_expert(20, 10, seed=1, D_range=(20.0, 40.0)).as_dict()
    return {key: expert[key] for key in ("A_bar", "B_bar", "D", "K")}


async def measure(
    base_url: str, evaluator: dict, reader: dict, dataset: str, evaluators: int, seconds: float
):
    """The reader's latencies (ms), and the evaluator's answers (status: count)."""
    body, latencies, answers = evaluation_body(), [], {}
    deadline = time.perf_counter() + seconds
    timeout = aiohttp.ClientTimeout(total=120)
    async with (
        aiohttp.ClientSession(base_url, headers=evaluator, timeout=timeout) as evaluating,
        aiohttp.ClientSession(base_url, headers=reader, timeout=timeout) as reading,
    ):

        async def evaluate_forever():
            while time.perf_counter() < deadline:
                async with evaluating.post("/v1/evaluations", json=body) as response:
                    await response.read()
                    answers[response.status] = answers.get(response.status, 0) + 1

        async def read_forever():
            while time.perf_counter() < deadline:
                start = time.perf_counter()
                async with reading.get(f"/v1/datasets/{dataset}") as response:
                    await response.read()
                latencies.append((time.perf_counter() - start) * 1000)

        await asyncio.gather(read_forever(), *(evaluate_forever() for _ in range(evaluators)))
    return latencies, answers


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}")
    print("| evaluations in | evaluating clients | GET p50 ms | GET p99 ms | evaluations answered |")
    print("|---|---:|---:|---:|---|")
    for processes in (0, 1):
        with tempfile.TemporaryDirectory() as directory:
            url = f"sqlite:///{directory}/rlqr.db"
            settings = {"RLQR_EVALUATION_PROCESSES": processes, "RLQR_RATE_LIMIT": "100000/second"}
            with running_service(url, workers=0, **settings) as service:
                database = Database(url)
                with database.session() as session:
                    reader = {"Authorization": f"Bearer {create_key(session, 'reader')}"}
                database.engine.dispose()
                dataset = httpx.post(f"{service.base_url}/v1/datasets", headers=reader, json=ONE_STEP).json()[
                    "id"
                ]
                # One evaluation first: the pool's process starts on the first (torch's import).
                first = evaluation_body()
                httpx.post(
                    f"{service.base_url}/v1/evaluations", headers=service.headers, json=first, timeout=120
                )
                for evaluators in (0, 4):
                    latencies, answers = asyncio.run(
                        measure(service.base_url, service.headers, reader, dataset, evaluators, args.seconds)
                    )
                    p50, p99 = statistics.median(latencies), statistics.quantiles(latencies, n=100)[98]
                    where = "a thread of the API" if processes == 0 else "a process of their own"
                    print(
                        f"| {where} | {evaluators} | {p50:.1f} | {p99:.1f} | {answers or '-'} |", flush=True
                    )


if __name__ == "__main__":
    main()
