"""End to end over real HTTP: uvicorn and a worker as processes on a temporary SQLite file."""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import torch

from robustlqr.imitation import demonstrations, synthetic_expert
from robustlqr.layers import robust_lqr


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
        yield httpx.Client(base_url=base, headers=headers, timeout=30)
    finally:
        for process in (worker, api):
            if process is not None:
                process.terminate()
                process.wait(timeout=30)


def test_a_robust_fit_over_http_moves_K_towards_the_experts(service):
    system = synthetic_expert(2, 1, seed=3, D_range=(20.0, 40.0))
    trajectories = demonstrations(system, 32, 12, torch.Generator().manual_seed(0))
    dataset = service.post(
        "/v1/datasets",
        json={
            "name": "expert",
            "trajectories": [
                {"states": t.states.tolist(), "actions": t.actions.tolist()} for t in trajectories
            ],
            "ground_truth": system.as_dict(),
        },
    )
    assert dataset.status_code == 201, dataset.text
    known = {k: v for k, v in system.as_dict().items() if k in ("A_bar", "B_bar", "sigma", "Q", "R")}
    initial_D = 100.0 * torch.eye(3, dtype=torch.float64)
    spec = {
        "dataset_id": dataset.json()["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": known,
        "init": {"D": initial_D.tolist()},
        "loss": "action",
        "iterations": 25,
        "optimizer": {"lr": 0.05},
    }
    started = time.monotonic()
    fit = service.post("/v1/fits", json=spec)
    assert fit.status_code == 202, fit.text
    location = fit.headers["location"]
    while (state := service.get(location).json()["state"]) in ("queued", "running"):
        assert time.monotonic() - started < 120, "the fit did not finish in 2 minutes"
        time.sleep(0.3)
    assert state == "succeeded", service.get(location).json()
    elapsed = time.monotonic() - started
    K = torch.tensor(service.get(f"{location}/controller").json()["K"], dtype=torch.float64)
    initial_K = robust_lqr(system.A_bar, system.B_bar, system.Q, system.R, initial_D, system.sigma).K
    error, initial_error = float((K - system.K).norm()), float((initial_K - system.K).norm())
    print(
        f"\nend to end: fit took {elapsed:.1f} s; |K - K*| = {error:.4f} (initial guess {initial_error:.4f})"
    )
    assert error < 0.5 * initial_error
