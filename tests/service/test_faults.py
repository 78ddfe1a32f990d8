"""Faults, with real processes and a real SQLite file: workers killed at random moments, the
API killed while clients post, the database locked, graceful shutdown."""

import json
import os
import random
import signal
import sqlite3
import threading
import time
from contextlib import contextmanager

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.db import Database
from app.main import create_app
from app.models import Dataset, DatasetTrajectory, Fit, FitAttempt
from tests.service.conftest import BOTH_DATABASES
from tests.service.processes import (
    Served,
    free_port,
    long_robust_fit,
    seed_sweep,
    start_serve,
    start_worker,
    stop,
    wait_for,
)

# A few kills by default; scripts/soak runs the full trial (RLQR_KILL_TRIALS=20).
KILL_TRIALS = int(os.environ.get("RLQR_KILL_TRIALS", "3"))


@contextmanager
def write_lock(settings):
    """Another process's write transaction on the SQLite file, held until the block ends."""
    connection = sqlite3.connect(settings.database_url.removeprefix("sqlite:///"), isolation_level=None)
    connection.execute("BEGIN IMMEDIATE")
    try:
        yield
    finally:
        connection.execute("ROLLBACK")
        connection.close()


@pytest.mark.processes
@BOTH_DATABASES
def test_workers_killed_at_random_moments_lose_no_fit(client, alice, settings, database, expert_payload):
    # Long enough that a group of the four cannot end between a worker's claim and its kill (up
    # to 1.4 s): trained as a cohort, 400 iterations came to take about a second, and a trial
    # then found nothing left to claim.
    batch = seed_sweep(client, alice, expert_payload, seeds=4, iterations=2000)
    with database.session() as session:  # room for every kill: each fit must end succeeded here
        session.execute(Fit.__table__.update().values(max_attempts=KILL_TRIALS + 1))
        session.commit()
    moments = random.Random(0)
    kills_mid_fit = 0

    def running_on(worker) -> int:
        """Fits this worker process is running (worker ids are host:pid:suffix)."""
        with database.session() as session:
            mine = Fit.worker_id.like(f"%:{worker.pid}:%")
            return session.scalar(select(func.count()).where(Fit.state == "running", mine))

    for _ in range(KILL_TRIALS):
        worker = start_worker(settings, lease_seconds=1.0, RLQR_PROGRESS_INTERVAL_SECONDS="0.2")
        wait_for(lambda worker=worker: running_on(worker), 120, "the worker to claim a fit")
        time.sleep(moments.uniform(0.0, 1.0))  # a random moment of the fit
        kills_mid_fit += running_on(worker) > 0
        worker.send_signal(signal.SIGKILL)
        worker.wait(timeout=10)
        time.sleep(1.0)  # the lease runs out: the next worker requeues the fit
    last = start_worker(settings, lease_seconds=1.0, RLQR_PROGRESS_INTERVAL_SECONDS="0.2")
    try:
        counts = wait_for(
            lambda: (
                (c := client.get(f"/v1/batches/{batch['id']}", headers=alice).json()["counts"])["succeeded"]
                == len(batch["fit_ids"])
                and c
            ),
            240,
            "the queue to drain",
        )
    finally:
        stop(last)
    assert counts["running"] == counts["queued"] == counts["failed"] == 0
    assert kills_mid_fit >= KILL_TRIALS - max(1, KILL_TRIALS // 10), kills_mid_fit  # the kills hit fits
    with database.session() as session:
        for fit_id in batch["fit_ids"]:
            attempts = session.scalars(
                select(FitAttempt).where(FitAttempt.fit_id == fit_id).order_by(FitAttempt.attempt)
            ).all()
            assert [a.outcome for a in attempts][-1] == "succeeded"
            assert all(a.outcome in ("lease expired", "released") for a in attempts[:-1])


@pytest.mark.processes
@BOTH_DATABASES
def test_the_api_killed_while_clients_post_keeps_every_answered_write(tmp_path, database_url, expert_payload):
    port = free_port()  # each round's API on the same port and database, with the same key

    def start_api() -> Served:  # no rate limit: every answered write is read back at the end
        return start_serve(tmp_path, database_url=database_url, port=port, RLQR_RATE_LIMIT="1000000/second")

    acknowledged: list[str] = []
    for _round in range(3):
        api = start_api()
        base, headers = api.url, api.headers  # the same each round
        stop_posting = threading.Event()

        def post(base=base, headers=headers, stop_posting=stop_posting):
            with httpx.Client(base_url=base, headers=headers, timeout=10) as http:
                while not stop_posting.is_set():
                    try:
                        response = http.post("/v1/datasets", json=expert_payload)
                    except httpx.TransportError:
                        continue
                    if response.is_success:
                        acknowledged.append(response.json()["id"])

        clients = [threading.Thread(target=post) for _ in range(4)]
        for thread in clients:
            thread.start()
        time.sleep(2.0)
        api.process.send_signal(signal.SIGKILL)
        api.process.wait(timeout=10)
        api.client.close()
        stop_posting.set()
        for thread in clients:
            thread.join(timeout=30)
    assert len(acknowledged) > 10
    api = start_api()
    try:
        for dataset_id in acknowledged:
            assert api.client.get(f"/v1/datasets/{dataset_id}", headers=api.headers).status_code == 200
    finally:
        api.stop()
    with Database(database_url).session() as session:  # nothing half-written: every dataset whole
        for dataset in session.scalars(select(Dataset)):
            stored = session.scalar(select(func.count()).where(DatasetTrajectory.dataset_id == dataset.id))
            assert stored == dataset.trajectory_count == len(expert_payload["trajectories"])


def test_a_locked_database_is_a_503_with_retry_after(settings, database, alice, expert_payload):
    app = create_app(settings.model_copy(update={"database_busy_timeout_seconds": 0.2}))
    with TestClient(app) as client:
        with write_lock(settings):
            refused = client.post("/v1/datasets", json=expert_payload, headers=alice)
        assert refused.status_code == 503, refused.text
        assert refused.headers["retry-after"] == "1"
        assert refused.headers["content-type"].startswith("application/problem+json")
        assert client.get("/v1/datasets", headers=alice).json()["items"] == []  # nothing half-written
        assert client.post("/v1/datasets", json=expert_payload, headers=alice).status_code == 201


def test_writers_of_one_process_take_turns_and_one_kept_waiting_is_a_503(settings, alice, expert_payload):
    database = Database(settings.database_url, busy_timeout_seconds=0.2)
    with TestClient(create_app(settings, database)) as client:
        with database.write_session():  # this process's turn to write, held
            refused = client.post("/v1/datasets", json=expert_payload, headers=alice)
            assert client.get("/v1/datasets", headers=alice).status_code == 200  # readers need no turn
        assert refused.status_code == 503, refused.text
        assert refused.headers["retry-after"] == "1"
        assert client.get("/v1/datasets", headers=alice).json()["items"] == []
        assert client.post("/v1/datasets", json=expert_payload, headers=alice).status_code == 201


@pytest.mark.processes
def test_a_worker_backs_off_while_the_database_is_locked_then_resumes(
    client, alice, settings, expert_payload, tmp_path
):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    fit_id = client.post("/v1/fits", json=spec, headers=alice).json()["id"]
    log_path = tmp_path / "worker.log"
    with open(log_path, "w") as log, write_lock(settings):
        worker = start_worker(settings, log=log, RLQR_DATABASE_BUSY_TIMEOUT_SECONDS="0.1")
        try:
            wait_for(lambda: "database unavailable" in log_path.read_text(), 60, "the worker to back off")
        except AssertionError:
            stop(worker)
            raise
    try:
        wait_for(
            lambda: client.get(f"/v1/fits/{fit_id}", headers=alice).json()["state"] == "succeeded",
            60,
            "the fit after the lock",
        )
        assert worker.poll() is None  # the worker lived through it
    finally:
        stop(worker)


@pytest.mark.processes
@BOTH_DATABASES
def test_sigterm_releases_the_running_fit_at_once(client, alice, settings, database, expert_payload):
    fit_id = long_robust_fit(client, alice, expert_payload)
    worker = start_worker(settings, lease_seconds=600.0)  # a lease that would keep the fit for long
    try:
        wait_for(
            lambda: client.get(f"/v1/fits/{fit_id}", headers=alice).json()["progress"]["iteration"] > 0,
            60,
            "progress",
        )
    finally:
        worker.terminate()
        assert worker.wait(timeout=30) == 0
    fit = client.get(f"/v1/fits/{fit_id}", headers=alice).json()
    assert fit["state"] == "queued"
    with database.session() as session:
        assert session.scalars(select(FitAttempt.outcome)).all() == ["released"]
    second = start_worker(settings)
    try:
        wait_for(
            lambda: client.get(f"/v1/fits/{fit_id}", headers=alice).json()["state"] == "running",
            30,
            "another worker to take it",
        )
    finally:
        second.terminate()
        second.wait(timeout=30)


@pytest.mark.processes
def test_sigterm_lets_the_api_finish_the_request_in_flight(tmp_path, database_url):
    served = start_serve(tmp_path, database_url=database_url)
    api, base, headers = served.process, served.url, served.headers
    steps = 20
    trajectory = {"states": [[0.1, 0.2]] * (steps + 1), "actions": [[0.0]] * steps}
    large = {"name": "large", "trajectories": [trajectory] * 10_000}  # about 2 s to validate and store
    body = json.dumps(large).encode()
    sending = threading.Event()

    def chunks():
        """The body in two parts; the signal is sent once the first is on the connection."""
        yield body[: len(body) // 2]
        sending.set()
        time.sleep(0.2)
        yield body[len(body) // 2 :]

    answer = []
    posting = threading.Thread(
        target=lambda: answer.append(
            httpx.post(
                f"{base}/v1/datasets",
                content=chunks(),
                headers=headers | {"Content-Type": "application/json"},
                timeout=120,
            )
        )
    )
    posting.start()
    assert sending.wait(timeout=60)
    api.send_signal(signal.SIGTERM)
    posting.join(timeout=120)
    assert answer and answer[0].status_code == 201, answer
    assert api.wait(timeout=60) == -signal.SIGTERM  # uvicorn re-raises the signal once it has drained
    served.client.close()
    with Database(database_url).session() as session:
        assert session.scalar(select(func.count()).select_from(DatasetTrajectory)) == 10_000
