"""End to end over real HTTP: uvicorn and a worker as processes on a temporary SQLite file."""

import asyncio
import contextlib
import subprocess
import sys
import time

import httpx
import torch

from app.db import Database
from robustlqr.imitation import demonstrations, synthetic_expert
from robustlqr.layers import robust_lqr
from tests.service.conftest import key_for
from tests.service.processes import long_robust_fit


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


def test_open_event_streams_leave_the_api_answering_and_are_bounded_per_tenant(service, expert_payload):
    """More streams than the API's thread pool has threads (AnyIO's 40), each following a fit
    that waits in the queue (the one worker is busy), from three tenants: the API still answers at
    once. A tenant's streams past RLQR_MAX_STREAMS_PER_TENANT (20) are refused with a 429 while
    the others' open, and one closed makes room for the next."""
    database = Database(service.database_url)
    tenants = [dict(service.headers), key_for(database, "streams-b"), key_for(database, "streams-c")]
    database.engine.dispose()
    running = long_robust_fit(service, tenants[0], expert_payload, iterations=10_000)
    waiting = [long_robust_fit(service, headers, expert_payload) for headers in tenants]

    async def streams_then_requests():
        async with (
            httpx.AsyncClient(base_url=service.base_url, timeout=30) as http,
            contextlib.AsyncExitStack() as streams,
        ):

            async def opened(i: int) -> httpx.Response:
                stream = http.stream("GET", f"/v1/fits/{waiting[i]}/events", headers=tenants[i])
                return await streams.enter_async_context(stream)

            for i, count in ((0, 20), (1, 20), (2, 5)):
                for _ in range(count):
                    assert (await opened(i)).status_code == 200
            refused = await http.get(f"/v1/fits/{waiting[0]}/events", headers=tenants[0])
            listed = await http.get("/v1/fits", headers=tenants[2], timeout=5)
            third = await opened(2)
            async with http.stream("GET", f"/v1/fits/{waiting[1]}/events", headers=tenants[1]) as over:
                over_status = over.status_code
            return refused, listed, third.status_code, over_status

    refused, listed, third, over = asyncio.run(streams_then_requests())
    assert listed.status_code == 200 and third == 200 and over == 429
    assert refused.status_code == 429 and refused.headers["retry-after"] == "5"
    assert "20 event streams open here, the most it may" in refused.json()["detail"]
    # All closed: a tenant opens again.
    with service.stream("GET", f"/v1/fits/{waiting[0]}/events") as again:
        assert again.status_code == 200
    assert service.get(f"/v1/fits/{waiting[0]}").json()["state"] == "queued"
    # Cancelled: the module's service is shared, and a 2000-iteration fit left in its queue
    # would hold up the next test's fits.
    for fit_id, headers in [*zip(waiting, tenants, strict=True), (running, tenants[0])]:
        service.post(f"/v1/fits/{fit_id}/cancel", headers=headers)


def _finished(service, body: dict) -> str:
    fit = service.post("/v1/fits", json=body)
    assert fit.status_code == 202, fit.text
    deadline = time.monotonic() + 90
    while service.get(f"/v1/fits/{fit.json()['id']}").json()["state"] in ("queued", "running"):
        assert time.monotonic() < deadline, "the fit did not finish in 90 s"
        time.sleep(0.3)
    return fit.json()["id"]


def test_the_cli_prints_a_fits_warnings_and_fails_on_a_failed_fit(service, expert_payload):
    """`rlqr fit watch` against the running API: a gain worse than the other candidates succeeds
    with its warnings on stderr and the recommended gain; a failed fit exits non-zero with its
    error."""
    dataset = service.post("/v1/datasets", json=expert_payload).json()["id"]
    truth = expert_payload["ground_truth"]
    wrong_model = {"A_bar": truth["A_bar"], "B_bar": [[-b for b in row] for row in truth["B_bar"]]}
    warned = _finished(service, {"dataset_id": dataset, "layer": "dare", "known": wrong_model})
    infeasible = {"D": [[0.01 if i == j else 0.0 for j in range(3)] for i in range(3)]}
    failed = _finished(service, {"dataset_id": dataset, "init": infeasible, "iterations": 2})
    key = service.headers["Authorization"].removeprefix("Bearer ")
    command = [sys.executable, "-m", "cli", "fit", "watch", "--url", str(service.base_url), "--key", key]

    shown = subprocess.run([*command, warned], capture_output=True, text=True, timeout=60)
    assert shown.returncode == 0 and shown.stdout.strip() == "succeeded"
    assert "warning [worse_than_candidate]: on the held-out action error, the learned gain" in shown.stderr
    assert "recommended instead: " in shown.stderr

    shown = subprocess.run([*command, failed], capture_output=True, text=True, timeout=60)
    assert shown.returncode != 0 and "the fit failed: iteration 1" in shown.stderr
    assert "infeasible" in shown.stderr
