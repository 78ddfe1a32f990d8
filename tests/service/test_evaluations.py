"""Evaluations of a given gain, answered at once: in a process of their own, bounded."""

import asyncio
import os
import signal
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.services import evaluations
from robustlqr.errors import InaccurateSolutionError
from robustlqr.experiments.problems import stable_system
from robustlqr.imitation import synthetic_expert
from robustlqr.layers import dare_lqr
from tests.service.processes import children, gone, wait_for


def test_evaluation_of_a_gain(client, alice):
    A, B = stable_system(2, 1, seed=0)
    K = dare_lqr(A, B, [[1.0, 0.0], [0.0, 1.0]], [[1.0]], 0.5)
    single = client.post(
        "/v1/evaluations",
        json={"K": K.K.tolist(), "A": A.tolist(), "B": B.tolist(), "sigma": 0.5},
        headers=alice,
    )
    assert single.status_code == 200, single.text
    body = single.json()
    assert (
        body["stable"]
        and abs(body["stationary_cost"] - float(K.cost)) < 1e-8
        and body["worst_case_bound"] is None
    )
    D = [[50.0, 0, 0], [0, 50.0, 0], [0, 0, 50.0]]
    robust = client.post(
        "/v1/evaluations",
        json={"K": K.K.tolist(), "A_bar": A.tolist(), "B_bar": B.tolist(), "D": D, "sigma": 0.5},
        headers=alice,
    )
    assert robust.json()["worst_case_bound"] >= body["stationary_cost"]
    bad = client.post("/v1/evaluations", json={"K": [[1.0]], "A": A.tolist(), "B": B.tolist()}, headers=alice)
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "K"
    unstable = client.post(
        "/v1/evaluations",
        json={"K": [[0.0, 0.0]], "A": [[1.5, 0], [0, 0.5]], "B": [[0.0], [1.0]]},
        headers=alice,
    )
    assert unstable.json()["stable"] is False and unstable.json()["stationary_cost"] is None


def expert_evaluation(n: int, m: int) -> dict:
    expert = synthetic_expert(n, m, seed=1, D_range=(20.0, 40.0)).as_dict()
    return {key: expert[key] for key in ("A_bar", "B_bar", "D", "K")}


def test_a_certificate_past_the_equality_forms_reach_is_computed(client, alice):
    """n = 10, m = 5: the certificate's fast form fails there (Clarabel stops on a numerical
    error); the answer is still the bound, from the lifted form, equal to the expert's own."""
    response = client.post("/v1/evaluations", json=expert_evaluation(10, 5), headers=alice)
    assert response.status_code == 200, response.text
    assert response.json()["worst_case_bound"] == pytest.approx(23.552, rel=1e-3)
    assert response.json()["worst_case_error"] is None


@pytest.fixture
def in_thread_client(settings, database):
    """The service with its evaluations in a thread of this process (monkeypatch reaches it),
    one at a time."""
    in_thread = settings.model_copy(update={"evaluation_processes": 0, "evaluation_queue": 1})
    with TestClient(create_app(in_thread, database)) as test_client:
        yield test_client


@pytest.fixture
def pooled_client(settings, database):
    """The service with its evaluations in a process of their own, as `rlqr serve` runs them."""
    with TestClient(
        create_app(settings.model_copy(update={"evaluation_processes": 1}), database)
    ) as test_client:
        yield test_client


def test_a_certificate_the_solver_cannot_settle_is_reported_beside_the_rest(
    in_thread_client, alice, monkeypatch
):
    def failing(*args, **kwargs):
        raise InaccurateSolutionError("the certificate SDP could not be solved: (as Clarabel said)")

    monkeypatch.setattr(evaluations.assessment, "worst_case_bound", failing)
    response = in_thread_client.post("/v1/evaluations", json=expert_evaluation(2, 1), headers=alice)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["worst_case_bound"] is None and "as Clarabel said" in body["worst_case_error"]
    assert body["stable"] and body["stationary_cost"] > 0


@pytest.fixture
def held_evaluations(monkeypatch):
    """Evaluations that wait, once started, until the first event is set (the second says one
    has started)."""
    release, started = threading.Event(), threading.Event()
    computed = evaluations.evaluated

    def held(model):
        started.set()
        release.wait(timeout=30)
        return computed(model)

    monkeypatch.setattr(evaluations, "evaluated", held)
    return release, started


def test_evaluations_past_the_queue_are_refused_with_retry_after(in_thread_client, alice, held_evaluations):
    release, started = held_evaluations
    body = expert_evaluation(2, 1)
    with ThreadPoolExecutor(1) as pool:
        first = pool.submit(in_thread_client.post, "/v1/evaluations", json=body, headers=alice)
        assert started.wait(timeout=30)
        refused = in_thread_client.post("/v1/evaluations", json=body, headers=alice)
        release.set()
        assert first.result().status_code == 200
    assert refused.status_code == 503 and refused.headers["Retry-After"] == str(
        evaluations.RETRY_AFTER_SECONDS
    )
    assert refused.headers["content-type"] == "application/problem+json"
    assert in_thread_client.post("/v1/evaluations", json=body, headers=alice).status_code == 200


@pytest.mark.processes
def test_evaluations_in_a_process_answer_as_in_the_api_and_a_dead_process_is_replaced_unseen(
    pooled_client, alice
):
    body = expert_evaluation(2, 1)
    first = pooled_client.post("/v1/evaluations", json=body, headers=alice)
    assert first.status_code == 200 and first.json()["worst_case_bound"] > first.json()["stationary_cost"]
    ragged = pooled_client.post("/v1/evaluations", json=body | {"K": [[0.0], [0.0, 0.0]]}, headers=alice)
    assert ragged.status_code == 422 and [e["field"] for e in ragged.json()["errors"]] == [
        "K"
    ]  # pickled whole
    pool = [pid for pid, command in children(os.getpid()).items() if "spawn_main" in command]
    assert len(pool) == 1, children(os.getpid())
    os.kill(pool[0], signal.SIGKILL)
    wait_for(lambda: gone(pool[0]), 10, "the evaluation process to die")
    again = pooled_client.post("/v1/evaluations", json=body, headers=alice)
    answer = ("spectral_radius", "stationary_cost", "worst_case_bound", "request")
    assert again.status_code == 200, again.text
    assert {k: again.json()[k] for k in answer} == {k: first.json()[k] for k in answer}
    replaced = [pid for pid, command in children(os.getpid()).items() if "spawn_main" in command]
    assert len(replaced) == 1 and replaced != pool


def test_one_tenants_evaluations_past_its_share_are_429_and_leave_room_for_others(
    settings, database, alice, bob, held_evaluations
):
    shared = settings.model_copy(
        update={"evaluation_processes": 0, "evaluation_queue": 3, "max_evaluations_per_tenant": 1}
    )
    release, started = held_evaluations
    body = expert_evaluation(2, 1)
    with TestClient(create_app(shared, database)) as client, ThreadPoolExecutor(2) as pool:
        first = pool.submit(client.post, "/v1/evaluations", json=body, headers=alice)
        assert started.wait(timeout=30)
        refused = client.post("/v1/evaluations", json=body, headers=alice)
        others = pool.submit(client.post, "/v1/evaluations", json=body, headers=bob)
        release.set()
        assert first.result().status_code == 200 and others.result().status_code == 200
    assert refused.status_code == 429 and refused.headers["Retry-After"] == str(
        evaluations.RETRY_AFTER_SECONDS
    )
    assert "1 evaluations queued or running here, the most it may" in refused.json()["detail"]


@pytest.mark.processes
def test_a_process_killed_under_many_evaluations_is_replaced_once(settings):
    evaluator = evaluations.EvaluationPool(settings.model_copy(update={"evaluation_processes": 1}))
    made = []
    new_executor = evaluator._new_executor

    def counted():
        made.append(new_executor())
        return made[-1]

    evaluator._new_executor = counted
    model = evaluations.checked_model(evaluations.EvaluationCreate(**expert_evaluation(2, 1)), settings)

    async def four_then_a_kill():
        tasks = [asyncio.create_task(evaluator.run(model, f"tenant-{i % 2}")) for i in range(4)]
        while not (pool := [p for p, c in children(os.getpid()).items() if "spawn_main" in c]):
            await asyncio.sleep(0.05)
        os.kill(pool[0], signal.SIGKILL)  # while the four wait for it (it imports for seconds)
        return await asyncio.gather(*tasks)

    try:
        results = asyncio.run(four_then_a_kill())
    finally:
        asyncio.run(evaluator.close())
    assert len(made) == 1  # one replacement for the four, not four pools of 700 MB
    assert len({r.stationary_cost for r in results}) == 1 and results[0].stable
    assert len([p for p, c in children(os.getpid()).items() if "spawn_main" in c]) <= 1
