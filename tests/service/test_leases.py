"""Leases follow the worker, not the fit's progress (docs/queue.md, "Leases"): a fit whose last
phase outlasts its lease is not given to another worker while its own lives; the watchdog fails
a fit whose worker lives but shows no progress; a stopping worker gives a fit back from its
judging too. In-process workers on SQLite and PostgreSQL; a killed worker's fits: test_faults."""

import threading
import time

import pytest
from sqlalchemy import select

from app import fit_queue
from app.models import Fit, FitAttempt, FitResult, FitState
from robustlqr.imitation.outcome import FinalState
from tests.service.conftest import BOTH_DATABASES
from worker.main import run_group, run_worker

pytestmark = BOTH_DATABASES

SLOW_JUDGING_SECONDS = 3.0


def queue_fit(client, headers, payload) -> str:
    dataset = client.post("/v1/datasets", json=payload, headers=headers).json()["id"]
    queued = client.post(
        "/v1/fits", json={"dataset_id": dataset, "layer": "dare", "iterations": 3}, headers=headers
    )
    assert queued.status_code == 202, queued.text
    return queued.json()["id"]


@pytest.fixture
def slow_judging(monkeypatch):
    """Each fit's outcome judged SLOW_JUDGING_SECONDS late, in the judging phase, with no
    progress reported meanwhile (as a large system's certificates are)."""
    judge = FinalState.outcome

    def slowly(self, *args, **kwargs):
        time.sleep(SLOW_JUDGING_SECONDS)
        return judge(self, *args, **kwargs)

    monkeypatch.setattr(FinalState, "outcome", slowly)


def watch(database, fit_id: str, done: threading.Event) -> tuple[threading.Thread, list]:
    """Another worker, trying to requeue and claim while the fit runs; what it saw."""
    seen: list = []

    def running() -> bool:
        with database.session() as session:
            return session.get(Fit, fit_id).state == FitState.RUNNING

    def another_worker():
        while not done.is_set() and not running():  # the worker warms up, then claims it
            time.sleep(0.05)
        while not done.is_set():
            with database.session() as session:
                fit_queue.requeue_expired(session)
                claimed = fit_queue.claim(session, "another worker", lease_seconds=60)
                seen.append(("claimed", claimed.id if claimed else None))
            with database.session() as session:
                seen.append(("phase", session.get(Fit, fit_id).phase))
            time.sleep(0.1)

    thread = threading.Thread(target=another_worker)
    thread.start()
    return thread, seen


def test_a_fit_whose_judging_outlasts_its_lease_succeeds_on_its_one_attempt(
    client, alice, settings, database, expert_payload, slow_judging
):
    fit_id = queue_fit(client, alice, expert_payload)
    short = settings.model_copy(update={"lease_seconds": 1.0, "worker_heartbeat_seconds": 0.2})
    done = threading.Event()
    thread, seen = watch(database, fit_id, done)
    try:
        run_worker(short, once=True)
    finally:
        done.set()
        thread.join()
    assert ("claimed", fit_id) not in seen  # never another worker's
    assert any(kind == "phase" and (phase or "").startswith("judging candidates") for kind, phase in seen)
    with database.session() as session:
        fit = session.get(Fit, fit_id)
        assert fit.state == FitState.SUCCEEDED and fit.attempts == 1 and fit.phase is None, fit.error
        attempts = session.scalars(select(FitAttempt).where(FitAttempt.fit_id == fit_id)).all()
    assert [a.outcome for a in attempts] == ["succeeded"]


def test_the_watchdog_fails_a_fit_whose_worker_lives_but_shows_no_progress(
    client, alice, settings, database, expert_payload, slow_judging
):
    fit_id = queue_fit(client, alice, expert_payload)
    stalling = settings.model_copy(
        update={"lease_seconds": 1.0, "worker_heartbeat_seconds": 0.2, "fit_stall_seconds": 1.0}
    )
    run_worker(stalling, once=True)
    with database.session() as session:
        fit = session.get(Fit, fit_id)
        assert fit.state == FitState.FAILED and fit.attempts == 1
        assert "no progress for" in fit.error and "while judging candidates" in fit.error, fit.error
        assert session.scalars(select(FitAttempt.outcome)).all() == ["stalled"]
        assert session.get(FitResult, fit_id) is None  # the stuck worker's late result is not kept


def test_a_stopping_worker_gives_a_fit_back_from_its_judging(
    client, alice, settings, database, expert_payload, monkeypatch
):
    fit_id = queue_fit(client, alice, expert_payload)
    stopping = threading.Event()
    judge = FinalState.outcome

    def sigterm_while_judging(self, *args, **kwargs):
        stopping.set()  # what SIGTERM does; the judging's next phase stops the fit
        return judge(self, *args, **kwargs)

    monkeypatch.setattr(FinalState, "outcome", sigterm_while_judging)
    with database.session() as session:
        fit_queue.claim(session, "w1", lease_seconds=60)
    ended = run_group(database, settings, [fit_id], "w1", stopping)
    assert ended == {fit_id: "released"}
    with database.session() as session:
        fit = session.get(Fit, fit_id)
        assert fit.state == FitState.QUEUED and fit.worker_id is None
        assert session.scalars(select(FitAttempt.outcome)).all() == ["released"]


def test_a_fit_whose_worker_stops_beating_in_its_judging_goes_back_after_the_lease(
    client, alice, settings, database
):
    """A worker killed in a phase (its heartbeat and its reports stop): the lease runs out and the
    fit is queued again for another, as a fit killed mid-training is (test_faults)."""
    dataset = client.post("/v1/datasets", json=_small_dataset(), headers=alice).json()["id"]
    fit_id = client.post("/v1/fits", json={"dataset_id": dataset, "layer": "dare"}, headers=alice).json()[
        "id"
    ]
    with database.session() as session:
        fit_queue.claim(session, "w1", lease_seconds=1.0)
        progress = {fit_id: fit_queue.Progress(200, [], "judging candidates: the certificates of 4 gains")}
        fit_queue.report_progress(session, "w1", 1.0, progress)
        fit_queue.heartbeat(session, "w1", lease_seconds=1.0)  # alive: renewed
        assert fit_queue.requeue_expired(session) == 0
    time.sleep(1.2)  # then killed: nothing renews it
    with database.session() as session:
        assert fit_queue.requeue_expired(session) == 1
        fit = session.get(Fit, fit_id)
        assert fit.state == FitState.QUEUED and fit.phase is None and fit.worker_id is None
        assert session.scalars(select(FitAttempt.outcome)).all() == ["lease expired"]
        assert fit_queue.claim(session, "w2", lease_seconds=60).id == fit_id


def _small_dataset() -> dict:
    states = [[0.1 * (t + k) for k in range(2)] for t in range(4)]
    return {"name": "small", "trajectories": [{"states": states, "actions": [[0.0]] * 3}]}
