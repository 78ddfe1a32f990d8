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
