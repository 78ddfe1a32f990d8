"""Every validation rule: a request that hits it gets a 4xx problem naming the field, and the
database holds afterwards exactly what it held before."""

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.main import create_app
from app.models import Batch, Dataset, DatasetTrajectory, Fit, IdempotencyRecord


def snapshot(database) -> tuple:
    with database.session() as session:
        return tuple(
            session.scalar(select(func.count()).select_from(t))
            for t in (Dataset, DatasetTrajectory, Fit, Batch, IdempotencyRecord)
        )


@pytest.fixture
def small_client(settings, database):
    limits = {"max_trajectories": 3, "max_trajectory_length": 4, "max_state_dim": 3, "max_action_dim": 2}
    with TestClient(create_app(settings.model_copy(update=limits), database)) as client:
        yield client


def trajectory(n=2, m=1, steps=2):
    return {"states": [[0.1] * n for _ in range(steps + 1)], "actions": [[0.0] * m for _ in range(steps)]}


def test_the_rules_each_named(small_client, alice, database):
    client = small_client
    dataset = client.post(
        "/v1/datasets", json={"name": "ok", "trajectories": [trajectory()]}, headers=alice
    ).json()["id"]
    identity = [[1.0, 0.0], [0.0, 1.0]]
    good_fit = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"]}
    before = snapshot(database)
    cases = [
        ("/v1/datasets", {"name": "x", "trajectories": [trajectory()] * 4}, "trajectories"),
        ("/v1/datasets", {"name": "x", "trajectories": [trajectory(steps=5)]}, "trajectories[0].actions"),
        ("/v1/datasets", {"name": "x", "trajectories": [trajectory(n=4)]}, "trajectories[0].states"),
        ("/v1/datasets", {"name": "x", "trajectories": [trajectory(m=3)]}, "trajectories[0].actions"),
        (
            "/v1/datasets",
            {"name": "x", "trajectories": [{"states": [[0.1, 0.2]], "actions": []}]},
            "trajectories[0].actions",
        ),
        ("/v1/datasets", {"name": "", "trajectories": [trajectory()]}, "name"),
        ("/v1/fits", good_fit | {"learn": ["A_bar", "A_bar"]}, "learn"),
        ("/v1/fits", good_fit | {"known": {"A_bar": identity}}, "known"),
        ("/v1/fits", good_fit | {"init": {"Q": identity}}, "init"),
        ("/v1/fits", good_fit | {"known": {"Q": [[1.0, 2.0], [2.0, 1.0]]}}, "known.Q"),
        ("/v1/fits", good_fit | {"known": {"R": [[-1.0]]}}, "known.R"),
        (
            "/v1/fits",
            good_fit
            | {
                "learn": ["D", "A_bar", "B_bar"],
                "layer": "robust",
                "init": {"D": [[1.0]]},
                "known": {"sigma": 0.1},
            },
            "init.D",
        ),
        ("/v1/fits", good_fit | {"known": {"sigma": -1.0}}, "known.sigma"),
        ("/v1/fits", good_fit | {"layer": "robust", "learn": ["A_bar", "B_bar"]}, "known"),
        ("/v1/fits", good_fit | {"loss": "huber"}, "loss"),
        ("/v1/fits", good_fit | {"iterations": 10**6}, "iterations"),
        ("/v1/fits", good_fit | {"optimizer": {"name": "lbfgs"}}, "optimizer.name"),
        ("/v1/fits", good_fit | {"dataset_id": "ds_missing"}, None),
        ("/v1/fits", good_fit | {"trajectories": [trajectory()]}, "dataset_id"),
        ("/v1/batches", {"spec": good_fit, "sweep": {"colour": [1, 2]}}, "sweep.colour"),
        ("/v1/batches", {"spec": good_fit, "fits": [good_fit]}, "fits"),
        ("/v1/evaluations", {"K": [[1.0, 0.0]], "A": identity}, "A"),
    ]
    for path, body, field in cases:
        response = client.post(path, json=body, headers=alice)
        assert 400 <= response.status_code < 500, (path, body, response.text)
        assert response.headers["content-type"].startswith("application/problem+json")
        if field is not None:
            assert field in [e["field"] for e in response.json().get("errors", [])], (field, response.json())
    malformed = client.post(
        "/v1/datasets",
        content=b'{"name": "x", "trajectories": [',
        headers=alice | {"Content-Type": "application/json"},
    )
    assert malformed.status_code == 422
    wrong_type = client.post(
        "/v1/datasets", content=b"name=x", headers=alice | {"Content-Type": "text/plain"}
    )
    assert wrong_type.status_code == 422
    assert snapshot(database) == before
