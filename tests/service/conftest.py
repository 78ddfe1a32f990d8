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

from app.core.config import Settings
from app.core.security import create_key
from app.db import Database
from app.main import create_app
from app.migrate import upgrade
from robustlqr.imitation import demonstrations, synthetic_expert


@pytest.fixture
def settings(tmp_path):
    url = f"sqlite:///{tmp_path / 'rlqr.db'}"
    upgrade(url)
    return Settings(database_url=url, progress_interval_seconds=0.0)


@pytest.fixture
def database(settings):
    return Database(settings.database_url)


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
def service(tmp_path):
    port = free_port()
    environment = os.environ | {"RLQR_DATABASE_URL": f"sqlite:///{tmp_path / 'rlqr.db'}"}
    key_file = tmp_path / "key"
    command = [sys.executable, "-m", "app.cli"]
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
