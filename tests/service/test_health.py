"""/healthz and /readyz: what a deployment's probes see when the database, its schema or the
workers are not there, and when they are."""

from datetime import timedelta
from unittest.mock import patch

from alembic import command
from fastapi.testclient import TestClient
from sqlalchemy import update

from app import fit_queue
from app.db import Database
from app.main import create_app
from app.migrate import alembic_config
from app.models import WorkerHeartbeat, now
from app.services.health import RecentReadiness, head_revision
from tests.service.conftest import BOTH_DATABASES


def checks_of(answer) -> dict[str, bool]:
    return {name: check["ok"] for name, check in answer.json()["checks"].items()}


@BOTH_DATABASES
def test_without_a_key_readiness_says_only_ready_or_not(client, database, alice):
    waiting = client.get("/readyz")
    assert (
        waiting.status_code == 503
        and waiting.json()["detail"] == "not ready"
        and "checks" not in waiting.json()
    )
    assert client.get("/readyz", headers={"Authorization": "Bearer not-a-key"}).status_code == 401
    with database.session() as session:
        fit_queue.heartbeat(session, "w1", lease_seconds=30)
    assert client.get("/readyz").json() == {"status": "ready"}
    assert checks_of(client.get("/readyz", headers=alice)) == {
        "database": True,
        "migrations": True,
        "workers": True,
    }


def test_readiness_is_checked_at_most_once_per_interval():
    checked = []

    def counting(database, settings):
        checked.append(1)
        return {}

    recent = RecentReadiness(seconds=60.0)
    with patch("app.services.health.readiness", counting):
        for _ in range(100):
            recent(None, None)
        assert len(checked) == 1
        RecentReadiness(seconds=0.0)(None, None)
        assert len(checked) == 2


@BOTH_DATABASES
def test_ready_once_a_worker_has_been_seen_lately_and_not_after(client, database, settings, alice):
    assert client.get("/healthz").json() == {"status": "ok"}
    client.headers.update(alice)  # the checks' details are told to a caller with a key
    waiting = client.get("/readyz")
    assert waiting.status_code == 503 and waiting.headers["content-type"].startswith(
        "application/problem+json"
    )
    assert checks_of(waiting) == {"database": True, "migrations": True, "workers": False}
    assert "no worker seen in the last 60 s" in waiting.json()["detail"]
    with database.session() as session:
        fit_queue.heartbeat(session, "w1", lease_seconds=30)
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready", ready.text
    assert ready.json()["checks"]["migrations"]["detail"] == f"at {head_revision()}"
    with database.session() as session:  # the worker not seen for longer than the window
        stale = now() - timedelta(seconds=settings.worker_seen_within_seconds + 1)
        session.execute(update(WorkerHeartbeat).values(seen_at=stale))
        session.commit()
    assert checks_of(client.get("/readyz"))["workers"] is False
    with database.session() as session:  # beating again, then signed off
        fit_queue.heartbeat(session, "w1", lease_seconds=30)
        assert client.get("/readyz").status_code == 200
        fit_queue.signed_off(session, "w1")
    assert client.get("/readyz").status_code == 503


@BOTH_DATABASES
def test_not_ready_on_a_schema_behind_this_code(client, database, settings, alice):
    client.headers.update(alice)
    with database.session() as session:
        fit_queue.heartbeat(session, "w1", lease_seconds=30)
    database.engine.dispose()
    command.downgrade(alembic_config(settings.database_url), "0007")
    answer = client.get("/readyz")
    assert answer.status_code == 503
    assert checks_of(answer) == {"database": True, "migrations": False, "workers": False}
    assert f"at 0007, this code expects {head_revision()}" in answer.json()["detail"]


def test_not_ready_without_the_database(settings):
    unreachable = "postgresql+psycopg://nobody@127.0.0.1:1/none"
    with TestClient(create_app(settings, Database(unreachable))) as client:
        assert client.get("/healthz").status_code == 200
        answer = client.get("/readyz")
        with_a_key = client.get("/readyz", headers={"Authorization": "Bearer a key no one can check"})
    assert answer.status_code == 503 and answer.headers["retry-after"] == "5"
    assert answer.json()["detail"] == "not ready" and "checks" not in answer.json()
    assert with_a_key.status_code == 503 and "checks" not in with_a_key.json()
