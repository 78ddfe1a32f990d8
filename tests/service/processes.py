"""Workers as processes, and waiting on what they do: shared by the process-level tests."""

import os
import subprocess
import sys
import time


def start_worker(
    settings, lease_seconds: float = 30.0, log=subprocess.DEVNULL, **environment
) -> subprocess.Popen:
    """`rlqr worker` as a process on the settings' database; `environment`: more RLQR_* values."""
    environment = (
        os.environ
        | {"RLQR_DATABASE_URL": settings.database_url, "RLQR_LEASE_SECONDS": str(lease_seconds)}
        | environment
    )
    return subprocess.Popen(
        [sys.executable, "-m", "cli", "worker"], env=environment, stdout=log, stderr=subprocess.STDOUT
    )


def wait_for(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def stop(*workers):
    for worker in workers:
        worker.terminate()
    for worker in workers:
        worker.wait(timeout=60)


def long_robust_fit(client, headers, payload, iterations=2000) -> str:
    dataset = client.post("/v1/datasets", json=payload, headers=headers).json()["id"]
    truth = payload["ground_truth"]
    known = {k: truth[k] for k in ("A_bar", "B_bar", "sigma", "Q", "R")}
    spec = {
        "dataset_id": dataset,
        "layer": "robust",
        "learn": ["D"],
        "known": known,
        "iterations": iterations,
        "loss": "action",
    }
    return client.post("/v1/fits", json=spec, headers=headers).json()["id"]


def seed_sweep(client, headers, payload, seeds: int, iterations: int) -> dict:
    """A new dataset from `payload` and a batch of `seeds` dare fits of it, one per seed (its JSON)."""
    dataset = client.post("/v1/datasets", json=payload, headers=headers).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": iterations}
    batch = client.post(
        "/v1/batches", json={"spec": spec, "sweep": {"seed": list(range(seeds))}}, headers=headers
    )
    assert batch.status_code == 202, batch.text
    return batch.json()


def run_batch(client, headers, batch: dict, workers: list, timeout: float) -> None:
    """Until every fit of the batch has succeeded (`workers` stopped afterwards, whatever happens)."""
    try:
        wait_for(
            lambda: (
                client.get(f"/v1/batches/{batch['id']}", headers=headers).json()["counts"]["succeeded"]
                == len(batch["fit_ids"])
            ),
            timeout,
            f"the {len(batch['fit_ids'])} fits of the batch",
        )
    finally:
        stop(*workers)
