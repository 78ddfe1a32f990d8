"""A running service for the client and CLI tests: `rlqr serve` (the API) and one worker as
processes on a fresh SQLite file, shared by a module's tests; the worker can be stopped for a
while (fits then stay queued). What the tests post: demonstrations of a double integrator."""

import contextlib
import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tests.service.processes import Served, free_port, start_serve, start_worker, stop


@dataclass
class Running:
    """A service for a module's tests: `rlqr serve` and a worker that can be stopped a while."""

    served: Served
    worker: subprocess.Popen | None = field(default=None)

    @property
    def url(self) -> str:
        return self.served.url

    @property
    def key(self) -> str:
        return self.served.key

    @property
    def database_url(self) -> str:
        return self.served.database_url

    def start_worker(self) -> None:
        self.worker = start_worker(self.served)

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
def running_service(directory: Path) -> Iterator[Running]:
    """`rlqr serve` and a worker on a fresh SQLite file in `directory`."""
    running = Running(start_serve(directory))
    try:
        running.start_worker()
        yield running
    finally:
        if running.worker is not None:
            stop(running.worker)
        running.served.stop()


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
