"""The scale-out path on the machine's PostgreSQL server: many workers, killed workers, and
moving an SQLite installation over."""

import signal

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.core.config import Settings
from app.database_copy import TargetNotEmptyError, copy_database
from app.db import Database
from app.main import create_app
from app.models import Base, FitAttempt
from tests.service.processes import long_robust_fit, run_batch, seed_sweep, start_worker, stop, wait_for
from worker.main import run_worker

POSTGRES_ONLY = pytest.mark.parametrize("database_url", ["postgresql"], indirect=True)


@POSTGRES_ONLY
def test_eight_workers_run_each_of_200_fits_exactly_once(client, alice, settings, database, expert_payload):
    batch = seed_sweep(client, alice, expert_payload, seeds=200, iterations=10)
    run_batch(client, alice, batch, [start_worker(settings) for _ in range(8)], timeout=600)
    with database.session() as session:
        attempts = session.scalars(select(FitAttempt)).all()
    assert sorted(a.fit_id for a in attempts) == sorted(batch["fit_ids"])  # one attempt each: no double claim
    assert {a.outcome for a in attempts} == {"succeeded"}
    assert len({a.worker_id for a in attempts}) > 1


@POSTGRES_ONLY
def test_fits_of_killed_workers_complete_on_the_others(client, alice, settings, database, expert_payload):
    fits = [long_robust_fit(client, alice, expert_payload, iterations=30) for _ in range(4)]
    workers = [start_worker(settings, lease_seconds=2.0) for _ in range(4)]
    try:
        wait_for(
            lambda: (
                sum(client.get(f"/v1/fits/{f}", headers=alice).json()["state"] == "running" for f in fits)
                >= 2
            ),
            120,
            "fits to run",
        )
        for victim in workers[:2]:
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=10)
        wait_for(
            lambda: all(
                client.get(f"/v1/fits/{f}", headers=alice).json()["state"] == "succeeded" for f in fits
            ),
            300,
            "the surviving workers",
        )
    finally:
        stop(*workers[2:])
    with database.session() as session:
        outcomes = session.scalars(select(FitAttempt.outcome)).all()
    assert outcomes.count("succeeded") == 4 and set(outcomes) <= {"succeeded", "lease expired"}


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_copying_sqlite_into_postgres_keeps_every_row_and_every_result_byte_for_byte(
    client, alice, bob, settings, database, expert_payload, fresh_postgres_url
):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    client.post("/v1/batches", json={"spec": spec, "sweep": {"seed": [0, 1, 2]}}, headers=alice)
    client.post("/v1/datasets", json=expert_payload, headers=bob | {"Idempotency-Key": "once"})
    run_worker(settings, once=True)
    queued = client.post("/v1/fits", json=spec, headers=alice).json()["id"]  # one left queued

    counts = copy_database(settings.database_url, fresh_postgres_url)
    assert counts["fits"] == 4 and counts["fit_metrics"] == 15 and counts["api_keys"] == 2

    copied = Database(fresh_postgres_url)
    for table in Base.metadata.sorted_tables:
        order = list(table.primary_key.columns)
        with database.engine.connect() as a, copied.engine.connect() as b:
            assert (
                a.execute(select(table).order_by(*order)).all()
                == b.execute(select(table).order_by(*order)).all()
            )
    paths = [
        "/v1/datasets",
        f"/v1/datasets/{dataset}/trajectories",
        "/v1/fits?page_size=500",
        f"/v1/fits/{queued}",
    ]
    fits = client.get("/v1/fits", headers=alice).json()["items"]
    paths += [
        f"/v1/fits/{f['id']}{tail}"
        for f in fits
        if f["state"] == "succeeded"
        for tail in ("/controller", "/metrics")
    ]
    with TestClient(create_app(Settings(database_url=fresh_postgres_url), copied)) as moved:
        for path in paths:
            assert moved.get(path, headers=alice).content == client.get(path, headers=alice).content, path
        moved_fit = moved.post("/v1/fits", json=spec, headers=alice)  # the copy is a working database
        assert moved_fit.status_code == 202
    copied.engine.dispose()
    with pytest.raises(TargetNotEmptyError):
        copy_database(settings.database_url, fresh_postgres_url)
