"""Moving an SQLite installation to the machine's PostgreSQL server: every row and result copied.
(Many workers and killed workers on PostgreSQL: test_workers.py.)"""

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.core.config import Settings
from app.database_copy import TargetNotEmptyError, copy_database
from app.db import Database
from app.main import create_app
from app.models import Base
from worker.main import run_worker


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
