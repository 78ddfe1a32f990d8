import os
import socket
import subprocess
import sys
import time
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


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request, tmp_path):
    """Each service test runs on both databases: a fresh SQLite file, a fresh PostgreSQL database."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'rlqr.db'}"
        upgrade(url)
        yield url
        return
    yield request.getfixturevalue("fresh_postgres_url")


@pytest.fixture
def fresh_postgres_url(postgres_template):
    """A new, migrated, empty database on the PostgreSQL server, dropped after the test."""
    with scratch_database(POSTGRES_SERVER, "rlqr_test", template=postgres_template) as url:
        yield url


@pytest.fixture
def settings(database_url):
    # Evaluations in a thread: a process of their own costs each app ~10 s to start, and the
    # tests of that process (test_evaluations.py, test_serve.py) ask for it.
    return Settings(database_url=database_url, progress_interval_seconds=0.0, evaluation_processes=0)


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


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def service(tmp_path, database_url):
    port = free_port()
    environment = os.environ | {"RLQR_DATABASE_URL": database_url}
    key_file = tmp_path / "key"
    command = [sys.executable, "-m", "cli"]
    api = subprocess.Popen(
        [*command, "serve", "--port", str(port), "--key-file", str(key_file)], env=environment, cwd=tmp_path
    )
    worker = None
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if key_file.exists() and httpx.get(f"{base}/v1/fits").status_code == 401:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        else:
            pytest.fail("the API did not come up")
        worker = subprocess.Popen([*command, "worker"], env=environment, cwd=tmp_path)
        headers = {"Authorization": f"Bearer {Path(key_file).read_text().strip()}"}
        client = httpx.Client(base_url=base, headers=headers, timeout=30)
        client.screenshot_path = tmp_path / "screenshot.png"
        yield client
    finally:
        for process in (worker, api):
            if process is not None:
                process.terminate()
                process.wait(timeout=30)
