"""Logs are JSON lines with a request id, and no key ever appears in them."""

import json

import pytest

from tests.service.processes import start_serve, start_worker, stop, wait_for

pytestmark = pytest.mark.processes


def test_api_and_worker_log_json_lines_with_request_ids_and_no_keys(tmp_path, settings, expert_payload):
    log_path, worker_log_path = tmp_path / "api.log", tmp_path / "worker.log"
    with open(log_path, "w") as log:
        served = start_serve(tmp_path, database_url=settings.database_url, log=log)
    worker_log = open(worker_log_path, "w")  # noqa: SIM115 (closed below, after the worker)
    worker = start_worker(settings, log=worker_log)
    try:
        key = served.key
        wrong_key = "rlqr_this-is-not-a-key-but-it-must-not-be-logged-either"
        http, headers = served.client, served.headers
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
        served.stop()
    api_lines = [json.loads(line) for line in log_path.read_text().splitlines()]
    worker_lines = [json.loads(line) for line in worker_log_path.read_text().splitlines()]
    access = [line for line in api_lines if line["logger"] == "rlqr.access"]
    assert {"trace-123"} <= {line["request_id"] for line in access}
    assert all(line["status"] and line["duration_ms"] >= 0 and "?" not in line["path"] for line in access)
    assert any(line["status"] == 401 for line in access)
    assert any(fit in line["message"] for line in worker_lines)
    everything = log_path.read_text() + worker_log_path.read_text()
    assert key not in everything and wrong_key not in everything and key[:12] not in everything
