"""Workers and `rlqr serve` as processes, and waiting on what they do: shared by the
process-level tests."""

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

RLQR = str(Path(sys.executable).with_name("rlqr"))  # the console script beside the interpreter


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_worker(
    settings, lease_seconds: float = 30.0, log=subprocess.DEVNULL, **environment
) -> subprocess.Popen:
    """`rlqr worker` as a process on the database of `settings` (anything with a database_url);
    `environment`: more RLQR_* values. Its heartbeat, which renews its leases, beats four times
    a lease (at most every 10 s, the default)."""
    environment = (
        os.environ
        | {
            "RLQR_DATABASE_URL": settings.database_url,
            "RLQR_LEASE_SECONDS": str(lease_seconds),
            "RLQR_WORKER_HEARTBEAT_SECONDS": str(min(10.0, lease_seconds / 4)),
        }
        | environment
    )
    return subprocess.Popen(
        [sys.executable, "-m", "cli", "worker"], env=environment, stdout=log, stderr=subprocess.STDOUT
    )


def wait_until_ready(logs: list[Path], timeout: float = 120) -> None:
    """Until every worker logging to one of `logs` is ready (imports and warm-up done: its line
    saying so logged), so that what follows meets workers that claim, not workers starting."""
    wait_for(
        lambda: all(" ready (warmed up in " in log.read_text() for log in logs),
        timeout,
        f"{len(logs)} workers to be ready",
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


def robust_sweep(client, headers, payload, seeds: int, iterations: int) -> dict:
    """A batch of `seeds` fits as `long_robust_fit`'s, one per seed (its JSON): one group."""
    dataset = client.post("/v1/datasets", json=payload, headers=headers).json()["id"]
    known = {k: payload["ground_truth"][k] for k in ("A_bar", "B_bar", "sigma", "Q", "R")}
    spec = {"dataset_id": dataset, "layer": "robust", "learn": ["D"], "known": known}
    spec |= {"iterations": iterations, "loss": "action"}
    batch = client.post(
        "/v1/batches", json={"spec": spec, "sweep": {"seed": list(range(seeds))}}, headers=headers
    )
    assert batch.status_code == 202, batch.text
    return batch.json()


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


def short_fit(client, headers, payload) -> str:
    """A new dataset from `payload` and a five-iteration dare fit of it, queued (its id)."""
    dataset = client.post("/v1/datasets", json=payload, headers=headers).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    fit = client.post("/v1/fits", json=spec, headers=headers)
    assert fit.status_code == 202, fit.text
    return fit.json()["id"]


@dataclass
class Served:
    """A running `rlqr serve`: its process, a client of its API, the default tenant's key."""

    process: subprocess.Popen
    client: httpx.Client
    headers: dict
    database_url: str

    @property
    def url(self) -> str:
        return str(self.client.base_url).rstrip("/")

    @property
    def key(self) -> str:
        return self.headers["Authorization"].removeprefix("Bearer ")

    def stop(self, timeout: float = 60) -> None:
        """SIGTERM, and wait for it to end."""
        self.client.close()
        self.process.terminate()
        self.process.wait(timeout=timeout)


def start_serve(
    directory: Path,
    *arguments: str,
    database_url: str | None = None,
    port: int | None = None,
    log=subprocess.DEVNULL,
    **environment,
) -> Served:
    """`rlqr serve` (the console script) in `directory`, on `port` (default a free one) and
    `database_url` (default a fresh SQLite file in `directory`), once it answers, its log on
    `log`; `arguments`
    go to serve, `environment` holds more RLQR_* values. The key file is `directory`'s
    rlqr.key: a server started again there finds it."""
    port, key_file = port or free_port(), directory / "rlqr.key"
    database_url = database_url or f"sqlite:///{directory / 'rlqr.db'}"
    environment = os.environ | {"RLQR_DATABASE_URL": database_url} | environment
    command = [RLQR, "serve", "--port", str(port), "--key-file", str(key_file), *arguments]
    # Its log lines (JSON) go to `log`; what it prints for a person (where the key is) does not.
    process = subprocess.Popen(command, env=environment, cwd=directory, stdout=subprocess.DEVNULL, stderr=log)
    client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)

    def answering() -> bool:
        try:
            return key_file.exists() and client.get("/v1/fits").status_code == 401
        except httpx.TransportError:
            return False

    try:
        wait_for(answering, 90, "rlqr serve to answer")
    except AssertionError:
        process.kill()
        process.wait()
        raise
    headers = {"Authorization": f"Bearer {key_file.read_text().strip()}"}
    return Served(process, client, headers, database_url)


def _stat(pid: int) -> list[str] | None:
    """/proc/PID/stat's fields after the command name (state, parent pid, ...), None if no such pid."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return stat[stat.rindex(")") + 2 :].split()  # the name, in parentheses, may hold spaces


def children(pid: int) -> dict[int, str]:
    """The living child processes of `pid`, each with its command line."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (stat := _stat(int(entry.name))) and stat[1] == str(pid):
            if stat[0] != "Z":
                found[int(entry.name)] = command_line(int(entry.name))
    return found


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except (FileNotFoundError, ProcessLookupError):
        return ""


def gone(pid: int) -> bool:
    """No such process any more, or only its zombie, left for its parent to reap."""
    stat = _stat(pid)
    return stat is None or stat[0] == "Z"
