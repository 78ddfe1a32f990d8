"""Revoking a key ends what it opened: its dashboard sessions and its event streams, at once;
another key of the same tenant keeps its own."""

import threading
import time

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, delete, inspect, select, text, update

from app import fit_queue
from app.core.security import digest, revoke_key
from app.migrate import alembic_config
from app.models import ApiKey, Base, DashboardSession, Fit, now
from tests.service.conftest import BOTH_DATABASES, key_for

REVOKED_EVENT = 'event: revoked\ndata: {"error": "the API key was revoked"}'


def bearer_key(headers: dict) -> str:
    return headers["Authorization"].removeprefix("Bearer ")


def revoke(database, key: str) -> None:
    """As `rlqr keys revoke PREFIX` does."""
    with database.session() as session:
        revoke_key(session, key[:12])


def key_id(database, key: str) -> str:
    with database.session() as session:
        return session.scalar(select(ApiKey.id).where(ApiKey.digest == digest(key)))


def session_key_ids(database) -> list[str]:
    """The key of every dashboard session in the database."""
    with database.session() as session:
        return sorted(session.scalars(select(DashboardSession.api_key_id)))


def sign_in(browser: TestClient, key: str) -> None:
    csrf = browser.get("/").cookies["rlqr_csrf"]
    signed_in = browser.post("/login", data={"key": key, "csrf": csrf}, follow_redirects=False)
    assert signed_in.status_code == 303 and "rlqr_session" in signed_in.cookies
    assert "Sign out" in browser.get("/").text


def deleted_after(seconds: float, database, fit_id: str) -> threading.Timer:
    """Ends a stream that would otherwise never end (with `end`, its fit deleted), so that the
    test fails instead of hanging."""

    def remove() -> None:
        with database.session() as session:
            session.execute(delete(Fit).where(Fit.id == fit_id))
            session.commit()

    timer = threading.Timer(seconds, remove)
    timer.start()
    return timer


def queued_fit(client, headers, payload) -> str:
    dataset = client.post("/v1/datasets", json=payload, headers=headers).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    return client.post("/v1/fits", json=spec, headers=headers).json()["id"]


def test_revoking_a_key_signs_out_its_dashboard_sessions_and_no_other(
    client, database, alice, expert_payload
):
    revoked, kept = bearer_key(alice), bearer_key(key_for(database, "alice"))
    fit_id = queued_fit(client, alice, expert_payload)
    with TestClient(client.app) as other_browser:
        sign_in(client, revoked)
        sign_in(other_browser, kept)
        assert session_key_ids(database) == sorted([key_id(database, revoked), key_id(database, kept)])

        revoke(database, revoked)

        assert session_key_ids(database) == [key_id(database, kept)]
        assert 'id="login"' in client.get("/").text
        fit_page = client.get(f"/fits/{fit_id}", follow_redirects=False)
        assert fit_page.status_code == 303 and fit_page.headers["location"] == "/"
        assert client.get(f"/fits/{fit_id}/plot.png").status_code == 401
        assert "Sign out" in other_browser.get("/").text
        assert other_browser.get(f"/fits/{fit_id}").status_code == 200


def test_a_session_whose_key_was_revoked_another_way_is_signed_out_and_deleted(client, database, alice):
    key = bearer_key(alice)
    sign_in(client, key)
    with database.session() as session:  # not through revoke_key: the session row stays
        session.execute(update(ApiKey).where(ApiKey.digest == digest(key)).values(revoked_at=now()))
        session.commit()
    assert session_key_ids(database) == [key_id(database, key)]

    assert 'id="login"' in client.get("/").text
    assert session_key_ids(database) == []


@pytest.mark.parametrize("fit_state", ["queued", "running"])
def test_an_event_stream_ends_with_a_revoked_event_when_its_key_is_revoked(
    client, database, alice, expert_payload, fit_state
):
    kept = key_for(database, "alice")
    fit_id = queued_fit(client, alice, expert_payload)
    if fit_state == "running":
        with database.session() as session:  # claimed, never run: the fit stays running
            assert fit_queue.claim(session, "a worker that never reports", lease_seconds=600).id == fit_id
    events_path = f"/v1/fits/{fit_id}/events"
    with (
        client.stream("GET", events_path, headers=alice) as revoked_stream,
        client.stream("GET", events_path, headers=kept) as kept_stream,
    ):
        assert revoked_stream.status_code == kept_stream.status_code == 200
        revoked_lines, kept_lines = revoked_stream.iter_lines(), kept_stream.iter_lines()
        for lines in (revoked_lines, kept_lines):  # each stream opens with when to connect again
            assert [next(lines), next(lines)] == ["retry: 2000", ""]
        if fit_state == "running":  # both streams follow the fit
            assert next(revoked_lines) == next(kept_lines) == "event: progress"

        revoke(database, bearer_key(alice))
        revoked_at = time.monotonic()
        watchdog = deleted_after(10, database, fit_id)
        try:
            events = "\n".join(revoked_lines).strip().split("\n\n")
        finally:
            watchdog.cancel()
        assert time.monotonic() - revoked_at < 3
        assert events[-1] == REVOKED_EVENT
        assert not any(event.startswith("event: end") for event in events)
        if fit_state == "running":  # the other key's stream goes on
            assert "event: progress" in [next(kept_lines) for _ in range(6)]


@BOTH_DATABASES
def test_the_migration_drops_sessions_signed_in_before_it_and_builds_the_models_schema(database_url):
    """Down to 0003, a session as 0003 stored it, up again: the session is gone (its users sign
    in again) and the schema is the models' on both databases."""
    config = alembic_config(database_url)
    command.downgrade(config, "0003")
    engine = create_engine(database_url)
    try:
        with engine.begin() as connection:
            signed_in, expires = "'2026-12-01 00:00:00+00'", "'2026-12-01 12:00:00+00'"
            connection.execute(text(f"INSERT INTO tenants VALUES ('ten_a', 'alice', {signed_in})"))
            connection.execute(
                text(f"INSERT INTO dashboard_sessions VALUES ('d', 'ten_a', {signed_in}, {expires})")
            )
        command.upgrade(config, "head")
        with engine.connect() as connection:
            assert connection.scalar(text("SELECT count(*) FROM dashboard_sessions")) == 0
            assert connection.scalar(text("SELECT count(*) FROM tenants")) == 1
            columns = {
                column["name"]: column for column in inspect(connection).get_columns("dashboard_sessions")
            }
            assert columns["api_key_id"]["nullable"] is False
            assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
    finally:
        engine.dispose()
