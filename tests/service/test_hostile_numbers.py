"""Numerically hostile but valid input: each fit fails with a message that says why, and the
worker goes on to the next fit."""

import signal

import numpy as np
import pytest
from sqlalchemy.exc import DataError

from app import fit_queue
from app.models import FitState
from tests.service.conftest import BOTH_DATABASES
from worker.main import run_worker


@pytest.fixture
def restored_signals():
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    yield
    for number, handler in handlers.items():
        signal.signal(number, handler)


def dataset(client, headers, states, actions) -> str:
    body = {
        "name": "hostile",
        "trajectories": [{"states": s, "actions": a} for s, a in zip(states, actions, strict=True)],
    }
    response = client.post("/v1/datasets", json=body, headers=headers)
    assert response.status_code == 201, response.text
    return response.json()["id"]


@BOTH_DATABASES
def test_hostile_fits_fail_with_their_reason_and_the_worker_goes_on(
    client, alice, settings, expert_payload, restored_signals
):
    rng = np.random.default_rng(0)
    ordinary = dataset(
        client,
        alice,
        [rng.normal(size=(6, 2)).tolist() for _ in range(8)],
        [rng.normal(size=(5, 1)).tolist() for _ in range(8)],
    )
    growth = [[[10.0 ** (150 + 30 * t), 0.0] for t in range(6)] for _ in range(8)]
    diverging = dataset(client, alice, growth, [[[row[0]] for row in s[:-1]] for s in growth])
    unstable_and_uncontrollable = {"A_bar": [[2.0, 0.0], [0.0, 0.5]], "B_bar": [[0.0], [1.0]]}
    cases = {
        "not stabilisable": {
            "dataset_id": ordinary,
            "layer": "dare",
            "learn": ["Q"],
            "known": unstable_and_uncontrollable,
        },
        "infeasible": {
            "dataset_id": ordinary,
            "layer": "robust",
            "learn": ["Q"],
            "known": {
                "A_bar": [[1.2, 0.3], [0.0, 0.9]],
                "B_bar": [[0.0], [1.0]],
                "D": (1e-3 * np.eye(3)).tolist(),
                "sigma": 0.1,
            },
        },
        "overflow": {"dataset_id": diverging, "layer": "dare", "learn": ["A_bar", "B_bar"]},
    }
    ids = {}
    for reason, spec in cases.items():
        response = client.post("/v1/fits", json=spec | {"iterations": 3}, headers=alice)
        assert response.status_code == 202, response.text
        ids[reason] = response.json()["id"]
    expert = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    good = client.post(
        "/v1/fits",
        json={"dataset_id": expert, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3},
        headers=alice,
    ).json()["id"]

    run_worker(settings, poll_seconds=0.0, once=True)

    for reason, fit_id in ids.items():
        fit = client.get(f"/v1/fits/{fit_id}", headers=alice).json()
        assert fit["state"] == "failed", fit
        assert reason in fit["error"], fit["error"]
    assert client.get(f"/v1/fits/{good}", headers=alice).json()["state"] == "succeeded"


def test_a_ground_truth_of_zeros_gives_finite_model_losses(client, alice, settings, expert_payload):
    """A relative distance to a zero matrix is infinite; the metrics give the absolute one (JSON
    and PostgreSQL's json have no infinity: the fit once failed on every attempt there)."""
    truth = expert_payload["ground_truth"] | {"A_bar": [[0.0, 0.0], [0.0, 0.0]]}
    body = expert_payload | {"ground_truth": truth}
    dataset = client.post("/v1/datasets", json=body, headers=alice).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    fit_id = client.post("/v1/fits", json=spec, headers=alice).json()["id"]
    run_worker(settings, poll_seconds=0.0, once=True)
    assert client.get(f"/v1/fits/{fit_id}", headers=alice).json()["state"] == "succeeded"
    metrics = client.get(f"/v1/fits/{fit_id}/metrics", headers=alice).json()["items"]
    assert metrics and all(set(m["model_losses"]) >= {"A_bar", "B_bar", "D"} for m in metrics)
    assert all(isinstance(v, float) for m in metrics for v in m["model_losses"].values())


@BOTH_DATABASES
def test_a_result_the_database_refuses_fails_the_fit_saying_so(
    client, alice, settings, expert_payload, monkeypatch
):
    """Not "lease expired on each of 3 attempts": the refusal is the fit's failure, at once."""
    finish_all = fit_queue.finish_all

    def refusing(session, worker_id, endings):
        if any(e.state == FitState.SUCCEEDED for e in endings):
            raise DataError(
                "INSERT INTO fit_results ...", None, ValueError("invalid input syntax for type json")
            )
        return finish_all(session, worker_id, endings)

    monkeypatch.setattr(fit_queue, "finish_all", refusing)
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
    fit_id = client.post("/v1/fits", json=spec, headers=alice).json()["id"]
    run_worker(settings, poll_seconds=0.0, once=True)
    fit = client.get(f"/v1/fits/{fit_id}", headers=alice).json()
    assert fit["state"] == "failed" and fit["attempts"] == 1, fit
    assert fit["error"] == "the result could not be stored: invalid input syntax for type json"
