"""The service as the benchmarks run it: `rlqr serve` and N `rlqr worker` processes on one
database, their logs in files, torn down at the end."""

import os
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx


@dataclass
class Service:
    base_url: str
    headers: dict
    logs: Path
    workers: list[subprocess.Popen]

    def log_text(self) -> str:
        return "".join(path.read_text() for path in sorted(self.logs.glob("*.log")))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def running_service(database_url: str | None, workers: int, api_processes: int = 1, **settings):
    """`settings`: RLQR_* values for every process (e.g. RLQR_RATE_LIMIT="100000/second")."""
    with tempfile.TemporaryDirectory(prefix="rlqr-bench-") as directory:
        directory = Path(directory)
        url = database_url or f"sqlite:///{directory / 'rlqr.db'}"
        environment = os.environ | {"RLQR_DATABASE_URL": url} | {k: str(v) for k, v in settings.items()}
        port, key_file = free_port(), directory / "key"
        command = [sys.executable, "-m", "cli"]
        processes = []

        def start(name: str, *arguments) -> subprocess.Popen:
            log = open(directory / f"{name}.log", "w")  # noqa: SIM115 (the process holds it)
            process = subprocess.Popen([*command, *arguments], env=environment, cwd=directory, stderr=log)
            processes.append(process)
            return process

        try:
            start(
                "api",
                "serve",
                "--port",
                str(port),
                "--key-file",
                str(key_file),
                "--processes",
                str(api_processes),
            )
            base = f"http://127.0.0.1:{port}"
            _wait_until_up(base, key_file)
            pool = [start(f"worker-{i}", "worker") for i in range(workers)]
            _wait_until_polling(directory, workers)
            headers = {"Authorization": f"Bearer {key_file.read_text().strip()}"}
            yield Service(base, headers, directory, pool)
        finally:
            for process in reversed(processes):
                process.terminate()
            for process in processes:
                process.wait(timeout=60)


def _wait_until_polling(directory: Path, workers: int) -> None:
    """Until every worker has started (imports done, logged its first line), so that a timing
    that follows measures work, not start-up."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        logs = [(directory / f"worker-{i}.log").read_text() for i in range(workers)]
        if all('"rlqr.worker"' in log for log in logs):
            return
        time.sleep(0.2)
    raise RuntimeError("the workers did not start")


def _wait_until_up(base: str, key_file: Path) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if key_file.exists() and httpx.get(f"{base}/v1/fits").status_code == 401:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError("the API did not come up")


def expert_dataset(count: int = 16, steps: int = 10) -> dict:
    """The small synthetic expert (n = 2, m = 1) the tests use, as a dataset body."""
    import torch

    from robustlqr.imitation import demonstrations, synthetic_expert

    system = synthetic_expert(2, 1, seed=3, D_range=(20.0, 40.0))
    trajectories = demonstrations(system, count, steps, torch.Generator().manual_seed(0))
    return {
        "name": "benchmark expert",
        "trajectories": [{"states": t.states.tolist(), "actions": t.actions.tolist()} for t in trajectories],
        "ground_truth": system.as_dict(),
    }
