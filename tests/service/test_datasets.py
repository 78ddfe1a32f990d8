"""Datasets over the API: JSON, .npz and CSV, paging, refusals that store nothing, the body limit."""

from sqlalchemy import func, select

from app.models import Dataset, DatasetTrajectory, Fit
from tests.service.conftest import BOTH_DATABASES
from worker.main import run_worker


def counts(database) -> tuple[int, int, int]:
    with database.session() as session:
        return tuple(
            session.scalar(select(func.count()).select_from(t)) for t in (Dataset, DatasetTrajectory, Fit)
        )


def test_dataset_round_trip_and_paging(client, alice, expert_payload):
    created = client.post("/v1/datasets", json=expert_payload, headers=alice)
    assert created.status_code == 201, created.text
    body = created.json()
    assert (body["n"], body["m"], body["trajectory_count"], body["has_ground_truth"]) == (2, 1, 16, True)
    assert body["lengths"] == [10] * 16 and created.headers["location"] == f"/v1/datasets/{body['id']}"
    assert client.get(f"/v1/datasets/{body['id']}", headers=alice).json() == body
    first = client.get(f"/v1/datasets/{body['id']}/trajectories?page_size=10", headers=alice).json()
    second = client.get(
        f"/v1/datasets/{body['id']}/trajectories?page_size=10&page_token={first['next_page_token']}",
        headers=alice,
    ).json()
    assert len(first["items"]) == 10 and len(second["items"]) == 6 and second["next_page_token"] is None
    assert first["items"][0] == expert_payload["trajectories"][0]
    assert [d["id"] for d in client.get("/v1/datasets", headers=alice).json()["items"]] == [body["id"]]
    assert client.delete(f"/v1/datasets/{body['id']}", headers=alice).status_code == 204
    assert client.get(f"/v1/datasets/{body['id']}", headers=alice).status_code == 404


def test_bad_datasets_are_refused_naming_the_field_and_store_nothing(client, alice, database, expert_payload):
    ragged = {"name": "x", "trajectories": [{"states": [[0.0, 1.0], [1.0]], "actions": [[0.5]]}]}
    short = {"name": "x", "trajectories": [{"states": [[0.0, 1.0]], "actions": [[0.5]]}]}
    mixed = {
        "name": "x",
        "trajectories": expert_payload["trajectories"][:1]
        + [{"states": [[0.0]] * 3, "actions": [[1.0]] * 2}],
    }
    bad_truth = expert_payload | {
        "ground_truth": expert_payload["ground_truth"] | {"D": [[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]}
    }
    cases = [
        (ragged, "trajectories[0].states"),
        (short, "trajectories[0].states"),
        (mixed, "trajectories[1].states"),
        (bad_truth, "ground_truth.D"),
        ({"name": "x", "trajectories": []}, "trajectories"),
        (
            {"name": "x", "trajectories": [{"states": [["NaN"], [1.0]], "actions": [[0.0]]}]},
            "trajectories[0].states[0][0]",
        ),
        (expert_payload | {"colour": "blue"}, "colour"),
    ]
    before = counts(database)
    for body, field in cases:
        response = client.post("/v1/datasets", json=body, headers=alice)
        assert response.status_code == 422, (field, response.text)
        assert response.headers["content-type"].startswith("application/problem+json")
        assert field in [e["field"] for e in response.json()["errors"]], (field, response.json())
    assert counts(database) == before


def test_a_body_beyond_the_limit_is_refused(settings, database, alice):
    from fastapi.testclient import TestClient

    from app.main import create_app

    small = settings.model_copy(update={"max_body_bytes": 1000})
    with TestClient(create_app(small, database)) as client:
        big = {"name": "x" * 2000, "trajectories": []}
        response = client.post("/v1/datasets", json=big, headers=alice)
        assert response.status_code == 413 and response.headers["content-type"] == "application/problem+json"
        assert client.get("/v1/datasets", headers=alice).status_code == 200


def test_npz_and_csv_uploads(client, alice, database):
    import io

    import numpy as np

    states = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2) / 10
    actions = np.ones((2, 3, 1))
    buffer = io.BytesIO()
    np.savez(buffer, states=states, actions=actions)
    response = client.post(
        "/v1/datasets/upload",
        data={"name": "npz"},
        files={"file": ("demo.npz", buffer.getvalue())},
        headers=alice,
    )
    assert response.status_code == 201, response.text
    assert (response.json()["n"], response.json()["m"], response.json()["lengths"]) == (2, 1, [3, 3])
    text = "trajectory,step,x1,x2,u1\na,0,1,0,-0.5\na,1,0.5,0,-0.2\na,2,0.3,0,\nb,0,0,1,0.1\nb,1,0,0.9,\n"
    response = client.post(
        "/v1/datasets/upload",
        data={"name": "csv"},
        files={"file": ("demo.csv", text.encode())},
        headers=alice,
    )
    assert response.status_code == 201, response.text
    assert response.json()["lengths"] == [2, 1]
    before = counts(database)
    for filename, content in (
        ("bad.npz", b"not a zip"),
        ("bad.csv", b"trajectory,step,x1,u1\na,0,1\n"),
        ("bad.txt", b""),
    ):
        response = client.post(
            "/v1/datasets/upload", data={"name": "bad"}, files={"file": (filename, content)}, headers=alice
        )
        assert response.status_code == 422 and response.json()["errors"][0]["field"] == "file", response.text
    assert counts(database) == before


@BOTH_DATABASES
def test_a_dataset_with_queued_or_running_fits_is_not_deleted(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    finished = client.post("/v1/fits", json=spec, headers=alice).json()["id"]
    run_worker(settings, once=True)
    queued = client.post("/v1/fits", json=spec, headers=alice).json()["id"]
    refused = client.delete(f"/v1/datasets/{dataset}", headers=alice)
    assert refused.status_code == 409 and "queued or running" in refused.json()["detail"]
    assert client.get(f"/v1/fits/{queued}", headers=alice).json()["state"] == "queued"  # nothing lost
    assert client.get(f"/v1/datasets/{dataset}", headers=alice).status_code == 200
    client.post(f"/v1/fits/{queued}/cancel", headers=alice)
    assert client.delete(f"/v1/datasets/{dataset}", headers=alice).status_code == 204
    for fit in (finished, queued):  # finished fits go with their dataset
        assert client.get(f"/v1/fits/{fit}", headers=alice).status_code == 404


def test_datasets_are_listed_newest_first_page_by_page(client, alice, expert_payload):
    # Past a page, the newest are the ones a caller is looking for (as with fits).
    made = [
        client.post("/v1/datasets", json=expert_payload | {"name": f"set {i}"}, headers=alice).json()["id"]
        for i in range(3)
    ]
    first = client.get("/v1/datasets?page_size=2", headers=alice).json()
    second = client.get(
        f"/v1/datasets?page_size=2&page_token={first['next_page_token']}", headers=alice
    ).json()
    assert [d["id"] for d in first["items"] + second["items"]] == made[::-1]
    assert second["next_page_token"] is None
