"""Idle workers are woken as fits are queued (`queue_wakeup`): a committed queueing announces,
one rolled back does not, and a waiter that cannot listen still waits out its time."""

import threading
import time

from app import queue_wakeup
from app.queue_wakeup import Waiter
from tests.service.conftest import BOTH_DATABASES

LONG = 60.0  # a wait that ends well before this was woken, not timed out


def listening(url: str) -> Waiter:
    """A waiter that has started to listen (PostgreSQL: its first wait opens the connection)."""
    waiter = Waiter(url)
    waiter.wait(0.01, threading.Event())
    return waiter


def woken(waiter: Waiter) -> bool:
    started = time.monotonic()
    waiter.wait(LONG, threading.Event())
    return time.monotonic() - started < LONG / 2


def announced_since(waiter: Waiter) -> bool:
    """Whether an announcement is waiting for `waiter`, without waiting for one."""
    if waiter.postgres:
        assert waiter.connection is not None
        return any(True for _ in waiter.connection.notifies(timeout=0.5, stop_after=1))
    return waiter._touched() != waiter.seen


@BOTH_DATABASES
def test_a_waiting_worker_is_woken_by_fits_queued_one_by_one_or_as_a_batch(
    client, alice, settings, expert_payload
):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    waiter = listening(settings.database_url)
    try:
        posted = client.post("/v1/fits", json={"dataset_id": dataset, "iterations": 1}, headers=alice)
        assert posted.status_code == 202, posted.text
        assert woken(waiter)
        sweep = {"spec": {"dataset_id": dataset, "iterations": 1}, "sweep": {"seed": [0, 1, 2]}}
        assert client.post("/v1/batches", json=sweep, headers=alice).status_code == 202
        assert woken(waiter)
        assert not announced_since(waiter)  # the batch's three fits: one announcement
    finally:
        waiter.close()


@BOTH_DATABASES
def test_fits_refused_or_rolled_back_announce_nothing(client, alice, settings, database, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    waiter = listening(settings.database_url)
    try:
        refused = client.post("/v1/fits", json={"dataset_id": dataset, "learn": ["X"]}, headers=alice)
        assert refused.status_code == 422
        with database.session() as session:
            queue_wakeup.announce(session)
            session.rollback()
        assert not announced_since(waiter)
    finally:
        waiter.close()


def test_a_waiter_that_cannot_listen_waits_out_its_time_and_says_so(caplog):
    waiter = Waiter("postgresql+psycopg://nobody@127.0.0.1:1/nothing")
    started = time.monotonic()
    waiter.wait(0.3, threading.Event())
    assert time.monotonic() - started >= 0.3
    assert "not listening for queued fits" in caplog.text
    stopping = threading.Event()
    stopping.set()
    started = time.monotonic()
    waiter.wait(LONG, stopping)  # a stopping worker does not wait
    assert time.monotonic() - started < LONG / 2


def test_the_wake_up_file_is_never_written_through_a_link_and_a_file_that_cannot_be_touched_is_said(
    tmp_path, caplog, monkeypatch
):
    target = tmp_path / "elsewhere" / "created"
    link = tmp_path / "rlqr.db.queued"
    link.symlink_to(target)  # dangling
    with caplog.at_level("WARNING", logger="rlqr.queue"):
        queue_wakeup._touch(link)
        queue_wakeup._touch(link)  # said once
    assert not target.exists() and not target.parent.exists()
    said = [r.getMessage() for r in caplog.records if "cannot touch" in r.getMessage()]
    assert len(said) == 1 and "a symbolic link, not followed" in said[0]

    plain = tmp_path / "other.db.queued"
    queue_wakeup._touch(plain)
    assert plain.exists()
    before = plain.stat().st_mtime_ns
    time.sleep(0.01)
    queue_wakeup._touch(plain)
    assert plain.stat().st_mtime_ns > before

    def immutable(*_args, **_kwargs):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(queue_wakeup.os, "open", immutable)  # chattr +i: even root cannot write it
    caplog.clear()
    with caplog.at_level("WARNING", logger="rlqr.queue"):
        queue_wakeup._touch(tmp_path / "immutable.db.queued")
    assert any("Operation not permitted" in r.getMessage() for r in caplog.records)
