"""The service as the benchmarks run it: `rlqr serve` and N `rlqr worker` processes on one
database (started as the tests start them, tests/service/processes.py), their logs in files,
torn down at the end."""

import subprocess
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from tests.service.processes import start_serve, start_worker, stop, wait_until_ready


@dataclass
class Service:
    base_url: str
    headers: dict
    logs: Path
    workers: list[subprocess.Popen]

    def log_text(self) -> str:
        return "".join(path.read_text() for path in sorted(self.logs.glob("*.log")))


@contextmanager
def running_service(database_url: str | None, workers: int, api_processes: int = 1, **settings):
    """`settings`: RLQR_* values for every process (e.g. RLQR_RATE_LIMIT="100000/second")."""
    environment = {name: str(value) for name, value in settings.items()}
    with tempfile.TemporaryDirectory(prefix="rlqr-bench-") as directory:
        directory = Path(directory)
        with open(directory / "api.log", "w") as log:
            arguments = ("--processes", str(api_processes))
            served = start_serve(directory, *arguments, database_url=database_url, log=log, **environment)
        pool: list[subprocess.Popen] = []
        try:
            for i in range(workers):
                with open(directory / f"worker-{i}.log", "w") as log:
                    pool.append(start_worker(served, log=log, **environment))
            wait_until_ready([directory / f"worker-{i}.log" for i in range(workers)])
            yield Service(served.url, served.headers, directory, pool)
        finally:
            stop(*pool)
            served.stop()


def expert_dataset(count: int = 16, steps: int = 10, n: int = 2, m: int = 1) -> dict:
    """A synthetic expert as a dataset body; by default the small one (n = 2, m = 1) the tests use."""
    import torch

    from robustlqr.imitation import demonstrations, synthetic_expert

    system = synthetic_expert(n, m, seed=3, D_range=(20.0, 40.0))
    trajectories = demonstrations(system, count, steps, torch.Generator().manual_seed(0))
    return {
        "name": "benchmark expert",
        "trajectories": [{"states": t.states.tolist(), "actions": t.actions.tolist()} for t in trajectories],
        "ground_truth": system.as_dict(),
    }
