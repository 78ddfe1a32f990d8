"""Logs are JSON lines with a request id, and no key ever appears in them."""

import json
import subprocess
import sys

import httpx

from tests.service.conftest import free_port
from tests.service.processes import start_worker, stop, wait_for


def test_api_and_worker_log_json_lines_with_request_ids_and_no_keys(tmp_path, settings, expert_payload):
    port, key_file, log_path = free_port(), tmp_path / "key", tmp_path / "api.log"
    base = f"http://127.0.0.1:{port}"
    command = [sys.executable, "-m", "cli", "--database-url", settings.database_url, "serve"]
    with open(log_path, "w") as log:
        api = subprocess.Popen([*command, "--port", str(port), "--key-file", str(key_file)], stderr=log)
    worker_log_path = tmp_path / "worker.log"
    worker_log = open(worker_log_path, "w")  # noqa: SIM115 (closed below, after the worker)
    worker = start_worker(settings, log=worker_log)
    try:
        wait_for(key_file.exists, 60, "the key file")
        key = key_file.read_text().strip()
        wrong_key = "rlqr_this-is-not-a-key-but-it-must-not-be-logged-either"
        with httpx.Client(base_url=base, timeout=30) as http:
            wait_for(lambda: _answers(http), 60, "the API")
            headers = {"Authorization": f"Bearer {key}"}
            traced = http.get("/v1/fits", headers=headers | {"X-Request-ID": "trace-123"})
            assert traced.headers["x-request-id"] == "trace-123"
            untraced = http.get(f"/v1/fits?page_size=1&key={key}", headers=headers)  # a key in a query
            assert len(untraced.headers["x-request-id"]) == 32
            assert http.get("/v1/fits", headers={"Authorization": f"Bearer {wrong_key}"}).status_code == 401
            dataset = http.post("/v1/datasets", json=expert_payload, headers=headers).json()["id"]
            spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
            fit = http.post("/v1/fits", json=spec, headers=headers).json()["id"]
            wait_for(
                lambda: http.get(f"/v1/fits/{fit}", headers=headers).json()["state"] == "succeeded",
                60,
                "the fit",
            )
    finally:
        stop(worker)
        worker_log.close()
        api.terminate()
        api.wait(timeout=30)
    api_lines = [json.loads(line) for line in log_path.read_text().splitlines()]
    worker_lines = [json.loads(line) for line in worker_log_path.read_text().splitlines()]
    access = [line for line in api_lines if line["logger"] == "rlqr.access"]
    assert {"trace-123"} <= {line["request_id"] for line in access}
    assert all(line["status"] and line["duration_ms"] >= 0 and "?" not in line["path"] for line in access)
    assert any(line["status"] == 401 for line in access)
    assert any(fit in line["message"] for line in worker_lines)
    everything = log_path.read_text() + worker_log_path.read_text()
    assert key not in everything and wrong_key not in everything and key[:12] not in everything


def _answers(http) -> bool:
    try:
        return http.get("/v1/fits").status_code == 401
    except httpx.TransportError:
        return False
