"""A running service for the client and CLI tests: `rlqr serve` (the API) and one worker as
processes on a fresh database, shared by a module's tests; the worker can be stopped for a
while (fits then stay queued)."""

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import httpx
import numpy as np

from tests.postgres import scratch_database
from tests.service.conftest import POSTGRES_SERVER, free_port
from tests.service.processes import start_worker, stop, wait_for


@dataclass
class Running:
    url: str
    key: str
    database_url: str
    directory: Path
    api: subprocess.Popen
    worker: subprocess.Popen | None = field(default=None)

    def start_worker(self) -> None:
        self.worker = start_worker(SimpleNamespace(database_url=self.database_url))

    @contextlib.contextmanager
    def without_worker(self) -> Iterator[None]:
        """No worker while the block runs (one is started again afterwards)."""
        if self.worker is not None:
            stop(self.worker)
            self.worker = None
        try:
            yield
        finally:
            self.start_worker()

    def environment(self, **more: str) -> dict[str, str]:
        """This process's environment without any RLQR_* key or URL, and `more`."""
        clean = {k: v for k, v in os.environ.items() if not k.startswith("RLQR_")}
        return clean | more


@contextlib.contextmanager
def running_service(directory: Path, database_url: str) -> Iterator[Running]:
    port, key_file = free_port(), directory / "serve.key"
    environment = os.environ | {"RLQR_DATABASE_URL": database_url}
    command = [sys.executable, "-m", "cli", "serve", "--port", str(port), "--key-file", str(key_file)]
    api = subprocess.Popen(
        command, env=environment, cwd=directory, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
    )
    url = f"http://127.0.0.1:{port}"

    def answering() -> bool:
        try:
            return key_file.exists() and httpx.get(f"{url}/v1/fits").status_code == 401
        except httpx.TransportError:
            return False

    running = Running(url, "", database_url, directory, api)
    try:
        wait_for(answering, 90, "rlqr serve to answer")
        running.key = key_file.read_text().strip()
        running.start_worker()
        yield running
    finally:
        if running.worker is not None:
            stop(running.worker)
        stop(api)


@contextlib.contextmanager
def database_for(kind: str, directory: Path, postgres_template: str | None) -> Iterator[str]:
    """A fresh database's URL: an SQLite file in `directory`, or a copy of the migrated template."""
    if kind == "sqlite":
        yield f"sqlite:///{directory / 'rlqr.db'}"
        return
    with scratch_database(POSTGRES_SERVER, "rlqr_client", template=postgres_template) as url:
        yield url


DT = 0.1
DOUBLE_INTEGRATOR = np.array([[1.0, DT], [0.0, 1.0]]), np.array([[0.5 * DT**2], [DT]])
EXPERT_K = np.array([[-2.0, -2.6]])  # a stabilising gain (u = K x)


def double_integrator(count: int = 8, steps: int = 15, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Demonstrations of EXPERT_K on the double integrator, with process and action noise."""
    A, B = DOUBLE_INTEGRATOR
    generator = np.random.default_rng(seed)
    trajectories = []
    for _ in range(count):
        x = generator.normal(size=2)
        states, actions = [x], []
        for _ in range(steps):
            u = EXPERT_K @ x + 0.05 * generator.normal(size=1)
            x = A @ x + B @ u + 0.01 * generator.normal(size=2)
            states.append(x)
            actions.append(u)
        trajectories.append((np.array(states), np.array(actions)))
    return trajectories


def closed_port() -> int:
    """A port nothing listens on."""
    return free_port()
