"""Batches, evaluations and Idempotency-Key."""

from sqlalchemy import func, select

from app.models import Dataset, Fit, FitAttempt
from robustlqr.experiments.problems import stable_system
from robustlqr.layers import dare_lqr
from worker.main import run_worker


def dataset_id(client, headers, payload) -> str:
    return client.post("/v1/datasets", json=payload, headers=headers).json()["id"]


def test_a_sweep_batch_runs_every_combination_once(client, alice, settings, database, expert_payload):
    spec = {
        "dataset_id": dataset_id(client, alice, expert_payload),
        "learn": ["A_bar", "B_bar"],
        "iterations": 3,
    }
    response = client.post(
        "/v1/batches",
        json={"spec": spec, "sweep": {"seed": [0, 1, 2], "layer": ["dare", "lmi"]}},
        headers=alice,
    )
    assert response.status_code == 202, response.text
    batch = response.json()
    assert len(batch["fit_ids"]) == 6
    run_worker(settings, once=True)
    done = client.get(f"/v1/batches/{batch['id']}", headers=alice).json()
    assert done["counts"]["succeeded"] == 6
    assert sorted((f["spec"]["seed"], f["layer"]) for f in done["fits"]) == sorted(
        (s, l) for s in (0, 1, 2) for l in ("dare", "lmi")
    )
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(FitAttempt)) == 6
    listed = client.get(f"/v1/fits?batch_id={batch['id']}&layer=lmi", headers=alice).json()["items"]
    assert len(listed) == 3


def test_a_bad_fit_in_a_batch_rejects_the_batch_naming_it(client, alice, database, expert_payload):
    ds = dataset_id(client, alice, expert_payload)
    with database.session() as session:
        fits_before = session.scalar(select(func.count()).select_from(Fit))
    body = {
        "fits": [
            {"dataset_id": ds, "layer": "dare", "learn": ["A_bar", "B_bar"]},
            {"dataset_id": ds, "layer": "dare", "known": {"A_bar": [[0.5]]}},
        ]
    }
    response = client.post("/v1/batches", json=body, headers=alice)
    assert response.status_code == 422 and response.json()["errors"][0]["field"].startswith("fits[1]")
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Fit)) == fits_before


def test_cancel_a_batch(client, alice, expert_payload):
    spec = {
        "dataset_id": dataset_id(client, alice, expert_payload),
        "layer": "dare",
        "learn": ["A_bar", "B_bar"],
    }
    batch = client.post("/v1/batches", json={"spec": spec, "sweep": {"seed": [0, 1]}}, headers=alice).json()
    cancelled = client.post(f"/v1/batches/{batch['id']}/cancel", headers=alice).json()
    assert cancelled["counts"]["cancelled"] == 2


def test_idempotency_key_replays_the_first_response(client, alice, database, expert_payload):
    headers = alice | {"Idempotency-Key": "upload-1"}
    first = client.post("/v1/datasets", json=expert_payload, headers=headers)
    again = client.post("/v1/datasets", json=expert_payload, headers=headers)
    assert first.status_code == again.status_code == 201 and first.json() == again.json()
    assert again.headers["location"] == first.headers["location"]
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Dataset)) == 1
    different = client.post("/v1/datasets", json=expert_payload | {"name": "other"}, headers=headers)
    assert different.status_code == 422 and different.json()["errors"][0]["field"] == "Idempotency-Key"
    spec = {"dataset_id": first.json()["id"], "layer": "dare", "learn": ["A_bar", "B_bar"]}
    fit_headers = alice | {"Idempotency-Key": "fit-1"}
    assert (
        client.post("/v1/fits", json=spec, headers=fit_headers).json()
        == client.post("/v1/fits", json=spec, headers=fit_headers).json()
    )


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
