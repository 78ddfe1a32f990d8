"""Workers as real processes on one database, on SQLite and on PostgreSQL: each fit run exactly
once by many workers, a running fit cancelled, the fits of killed workers (alone or a group)
finished by others."""

import os
import signal

import pytest
from sqlalchemy import select

from app.models import Fit, FitAttempt, FitState
from tests.service.conftest import BOTH_DATABASES
from tests.service.processes import (
    long_robust_fit,
    robust_sweep,
    run_batch,
    seed_sweep,
    start_worker,
    stop,
    wait_for,
    wait_until_ready,
)

pytestmark = [BOTH_DATABASES, pytest.mark.processes]

# The soak (scripts/soak) runs the scale-out figures: 200 fits on 8 workers.
EXACTLY_ONCE_FITS = int(os.environ.get("RLQR_EXACTLY_ONCE_FITS", "12"))
EXACTLY_ONCE_WORKERS = int(os.environ.get("RLQR_EXACTLY_ONCE_WORKERS", "3"))


def test_many_workers_run_each_fit_of_a_batch_exactly_once(
    client, alice, settings, database, expert_payload, tmp_path
):
    # The workers are ready before the batch is queued, its groups are of two and each takes
    # longer than an idle worker's poll: else the first worker up can drain a batch of short
    # fits before the others have claimed anything, and the test would not meet contention.
    logs = [tmp_path / f"worker-{i}.log" for i in range(EXACTLY_ONCE_WORKERS)]
    workers = []
    for log in logs:
        with open(log, "w") as file:
            workers.append(start_worker(settings, log=file, RLQR_GROUP_SIZE="2"))
    try:
        wait_until_ready(logs)
    except BaseException:
        stop(*workers)
        raise
    batch = seed_sweep(client, alice, expert_payload, seeds=EXACTLY_ONCE_FITS, iterations=300)
    run_batch(client, alice, batch, workers, timeout=600)
    with database.session() as session:
        attempts = session.scalars(select(FitAttempt)).all()
    assert sorted(a.fit_id for a in attempts) == sorted(batch["fit_ids"])  # one attempt each: no double claim
    assert {a.outcome for a in attempts} == {"succeeded"}
    assert len({a.worker_id for a in attempts}) > 1


def test_a_running_fit_cancelled_stops_and_keeps_a_partial_controller(
    client, alice, settings, database, expert_payload
):
    fit_id = long_robust_fit(client, alice, expert_payload, iterations=2000)
    worker = start_worker(settings, RLQR_PROGRESS_INTERVAL_SECONDS="0.2")
    try:
        wait_for(
            lambda: client.get(f"/v1/fits/{fit_id}", headers=alice).json()["progress"]["iteration"] >= 2,
            120,
            "the fit to run a few iterations",
        )
        cancelled = client.post(f"/v1/fits/{fit_id}/cancel", headers=alice)
        assert cancelled.status_code == 200 and cancelled.json()["state"] == "running"
        wait_for(
            lambda: client.get(f"/v1/fits/{fit_id}", headers=alice).json()["state"] == "cancelled",
            60,
            "the fit to stop",
        )
    finally:
        stop(worker)
    fit = client.get(f"/v1/fits/{fit_id}", headers=alice).json()
    controller = client.get(f"/v1/fits/{fit_id}/controller", headers=alice)
    assert controller.status_code == 200, controller.text
    controller = controller.json()
    assert controller["partial"] is True and controller["worst_case_cost"] > 0
    assert 2 <= fit["progress"]["iteration"] < 2000
    with database.session() as session:
        assert session.get(Fit, fit_id).state == FitState.CANCELLED


@pytest.mark.parametrize("grouped", [False, True], ids=["two fits, a worker each", "a group of three"])
def test_the_fits_of_killed_workers_are_finished_by_another(
    client, alice, settings, database, expert_payload, grouped
):
    # Long enough that the first fit cannot end between the wait below and the kills: 400
    # iterations of this fit came to take under 2 s, and ended before the second worker was up.
    if grouped:  # one worker claims the three fits of the batch and trains them side by side
        fits = robust_sweep(client, alice, expert_payload, seeds=3, iterations=4000)["fit_ids"]
    else:
        fits = [long_robust_fit(client, alice, expert_payload, iterations=4000) for _ in range(2)]

    def read() -> list[dict]:
        return [client.get(f"/v1/fits/{fit_id}", headers=alice).json() for fit_id in fits]

    victims = [start_worker(settings, lease_seconds=2.0) for _ in range(1 if grouped else len(fits))]
    survivor = None
    try:
        wait_for(
            lambda: all(f["state"] == "running" and f["progress"]["iteration"] > 0 for f in read()),
            120,
            "the fits to run",
        )
        for victim in victims:
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=10)
        survivor = start_worker(settings, lease_seconds=2.0)
        ended = wait_for(
            lambda: (found := read()) and all(f["state"] in ("succeeded", "failed") for f in found) and found,
            300,
            "the surviving worker",
        )
        assert [(f["state"], f["attempts"]) for f in ended] == [("succeeded", 2)] * len(fits)
    finally:
        stop(*(w for w in (survivor,) if w is not None))
    with database.session() as session:
        for fit_id in fits:
            attempts = session.scalars(
                select(FitAttempt).where(FitAttempt.fit_id == fit_id).order_by(FitAttempt.attempt)
            ).all()
            assert [a.outcome for a in attempts] == ["lease expired", "succeeded"]
            assert attempts[0].worker_id != attempts[1].worker_id


def test_a_running_worker_makes_the_service_ready_and_its_stop_undoes_it(client, settings, alice):
    assert client.get("/readyz").status_code == 503
    worker = start_worker(settings)
    try:
        wait_for(lambda: client.get("/readyz").status_code == 200, 120, "the worker's heartbeat")
    finally:
        stop(worker)
    answer = client.get("/readyz", headers=alice)  # signed off as it stopped: not waiting for its beat to age
    assert answer.status_code == 503 and answer.json()["checks"]["workers"]["ok"] is False
