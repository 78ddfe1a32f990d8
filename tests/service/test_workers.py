"""Workers as real processes on one SQLite file: no double runs, cancellation, a killed worker."""

import signal

from sqlalchemy import select

from app.models import FitAttempt
from tests.service.processes import long_robust_fit, run_batch, seed_sweep, start_worker, stop, wait_for


def test_two_workers_run_each_fit_of_a_batch_exactly_once(client, alice, settings, database, expert_payload):
    batch = seed_sweep(client, alice, expert_payload, seeds=6, iterations=20)
    run_batch(client, alice, batch, [start_worker(settings), start_worker(settings)], timeout=120)
    with database.session() as session:
        attempts = session.scalars(select(FitAttempt)).all()
    assert sorted(a.fit_id for a in attempts) == sorted(batch["fit_ids"])
    assert all(a.outcome == "succeeded" for a in attempts)


def test_cancel_a_running_fit(client, alice, settings, expert_payload):
    fit_id = long_robust_fit(client, alice, expert_payload)
    worker = start_worker(settings)
    try:
        wait_for(
            lambda: client.get(f"/v1/fits/{fit_id}", headers=alice).json()["progress"]["iteration"] > 0,
            60,
            "progress",
        )
        assert client.post(f"/v1/fits/{fit_id}/cancel", headers=alice).json()["state"] == "running"
        fit = wait_for(
            lambda: (
                (f := client.get(f"/v1/fits/{fit_id}", headers=alice).json())["state"] == "cancelled" and f
            ),
            30,
            "the cancel",
        )
        assert fit["progress"]["iteration"] < 2000
    finally:
        stop(worker)


def test_a_killed_workers_fit_is_finished_by_another(client, alice, settings, database, expert_payload):
    fit_id = long_robust_fit(client, alice, expert_payload, iterations=300)
    first = start_worker(settings, lease_seconds=2.0)
    second = None
    try:
        wait_for(
            lambda: client.get(f"/v1/fits/{fit_id}", headers=alice).json()["progress"]["iteration"] > 0,
            60,
            "progress",
        )
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        second = start_worker(settings, lease_seconds=2.0)
        fit = wait_for(
            lambda: (
                (f := client.get(f"/v1/fits/{fit_id}", headers=alice).json())["state"]
                in ("succeeded", "failed")
                and f
            ),
            120,
            "the second worker",
        )
        assert fit["state"] == "succeeded" and fit["attempts"] == 2
    finally:
        stop(*(w for w in (second,) if w is not None))
    with database.session() as session:
        outcomes = [a.outcome for a in session.scalars(select(FitAttempt).order_by(FitAttempt.attempt))]
    assert outcomes == ["lease expired", "succeeded"]
