import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import torch
from fastapi.testclient import TestClient
from sqlalchemy import make_url
from sqlalchemy.exc import OperationalError

from app.core.config import Settings
from app.core.security import create_key
from app.db import Database
from app.main import create_app
from app.migrate import upgrade
from robustlqr.imitation import demonstrations, synthetic_expert
from tests.postgres import scratch_database
from tests.service.processes import start_serve, start_worker, stop

# The server the PostgreSQL runs use (each test gets a fresh database on it). `.ci/run` starts
# it and sets RLQR_REQUIRE_POSTGRES=1, so that there a missing server fails instead of skipping.
POSTGRES_SERVER = os.environ.get(
    "RLQR_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)


@pytest.fixture(scope="session")
def postgres_template():
    """A migrated database on the server: each test's fresh database is a copy of it."""
    try:
        with scratch_database(POSTGRES_SERVER, f"rlqr_template_{os.getpid()}") as url:
            upgrade(url)
            yield make_url(url).database
    except OperationalError as error:
        if os.environ.get("RLQR_REQUIRE_POSTGRES"):
            raise
        pytest.skip(f"no PostgreSQL server at {make_url(POSTGRES_SERVER).host}: {error.orig}")


def pytest_generate_tests(metafunc):
    """A test that uses a database (`database_url`, or the running `service`) runs on SQLite, or
    on the databases its `databases` mark names, where what it checks is what the two do
    differently: the queue, locking, migrations, copies, the listing's JSON paths, the fuzz run."""
    marker = metafunc.definition.get_closest_marker("databases")
    for name in ("database_url", "service"):
        if name in metafunc.fixturenames:
            metafunc.parametrize(name, marker.args if marker else ["sqlite"], indirect=True)


BOTH_DATABASES = pytest.mark.databases("sqlite", "postgresql")
POSTGRES_ONLY = pytest.mark.databases("postgresql")


@pytest.fixture
def database_url(request, tmp_path):
    """A fresh database for the test (`fresh_database`)."""
    with fresh_database(request.param, tmp_path, request) as url:
        yield url


@pytest.fixture
def fresh_postgres_url(request, tmp_path):
    """A new, migrated, empty database on the PostgreSQL server, dropped after the test."""
    with fresh_database("postgresql", tmp_path, request) as url:
        yield url


@pytest.fixture
def settings(database_url):
    # Evaluations in a thread: a process of their own costs each app ~10 s to start, and the
    # tests of that process (test_evaluations.py, test_serve.py) ask for it.
    # Readiness checked afresh on every request: the health tests change what it finds.
    return Settings(
        database_url=database_url,
        progress_interval_seconds=0.0,
        evaluation_processes=0,
        readiness_cache_seconds=0.0,
    )


@pytest.fixture
def database(settings):
    database = Database(settings.database_url)
    yield database
    database.engine.dispose()  # PostgreSQL: no connection left open on the database to drop


@pytest.fixture
def client(settings, database):
    with TestClient(create_app(settings, database)) as test_client:
        yield test_client


def key_for(database, tenant: str) -> dict:
    with database.session() as session:
        return {"Authorization": f"Bearer {create_key(session, tenant)}"}


@pytest.fixture
def alice(database):
    return key_for(database, "alice")


@pytest.fixture
def bob(database):
    return key_for(database, "bob")


@pytest.fixture(scope="session")
def expert_payload():
    """A small synthetic expert (n = 2, m = 1) as a dataset body, with its ground truth."""
    system = synthetic_expert(2, 1, seed=3, D_range=(20.0, 40.0))
    trajectories = demonstrations(system, 16, 10, torch.Generator().manual_seed(0))
    return {
        "name": "expert",
        "trajectories": [{"states": t.states.tolist(), "actions": t.actions.tolist()} for t in trajectories],
        "ground_truth": system.as_dict(),
    }


@contextlib.contextmanager
def fresh_database(kind: str, directory: Path, request) -> Iterator[str]:
    """A new, migrated, empty database's URL: an SQLite file in `directory`, or a copy of the
    PostgreSQL template (dropped afterwards)."""
    if kind == "sqlite":
        url = f"sqlite:///{directory / 'rlqr.db'}"
        upgrade(url)
        yield url
        return
    template = request.getfixturevalue("postgres_template")
    with scratch_database(POSTGRES_SERVER, "rlqr_test", template=template) as url:
        yield url


@pytest.fixture(scope="module")
def service(request, tmp_path_factory):
    """`rlqr serve` and one `rlqr worker` as processes on a fresh database, shared by the
    module's tests: an httpx client of the API with the default tenant's key."""
    directory = tmp_path_factory.mktemp("service")
    with fresh_database(request.param, directory, request) as url:
        # The module's tests share the tenant: together they ask faster than its rate limit.
        served = start_serve(directory, database_url=url, RLQR_RATE_LIMIT="1000000/second")
        worker = start_worker(served)
        client = httpx.Client(base_url=served.url, headers=served.headers, timeout=30)
        client.screenshot_path = directory / "screenshot.png"
        client.database_url = url
        try:
            yield client
        finally:
            client.close()
            stop(worker)
            served.stop()
