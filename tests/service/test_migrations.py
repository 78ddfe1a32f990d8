"""The Alembic migrations build exactly the schema the models describe, on either database, and
carry stored results across."""

import json

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import text

from app.db import Database
from app.migrate import alembic_config, upgrade
from app.models import Base
from tests.service.conftest import BOTH_DATABASES
from worker.main import run_worker


@BOTH_DATABASES
def test_migrations_match_the_models(database_url):
    upgrade(database_url)  # the fixture's database is migrated already: a second run is a no-op
    database = Database(database_url)
    try:
        with database.engine.connect() as connection:
            differences = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    finally:
        database.engine.dispose()
    assert differences == []


def test_stored_warnings_become_coded_objects_and_back(client, alice, settings, database, expert_payload):
    """A result stored before warning codes (its warnings plain strings, as revision 0005 kept
    them) is read with each warning's code after the upgrade; the downgrade gives the strings."""
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    fit = client.post(
        "/v1/fits", json={"dataset_id": dataset["id"], "layer": "dare", "iterations": 2}, headers=alice
    )
    run_worker(settings, once=True)
    fit_id = fit.json()["id"]
    coded = client.get(f"/v1/fits/{fit_id}/controller", headers=alice).json()["warnings"]
    assert coded and all(w["code"] != "unclassified" for w in coded)

    config = alembic_config(settings.database_url)
    command.downgrade(config, "0005")
    with database.session() as session:
        stored = session.execute(text("SELECT warnings FROM fit_results")).scalar_one()
    assert (json.loads(stored) if isinstance(stored, str) else stored) == [w["message"] for w in coded]
    command.upgrade(config, "head")
    assert client.get(f"/v1/fits/{fit_id}/controller", headers=alice).json()["warnings"] == coded
