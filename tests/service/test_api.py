"""The API over the ASGI app: auth, tenancy, datasets, fits, validation as problem+json."""

from sqlalchemy import func, select

from app.models import Dataset, DatasetTrajectory, Fit
from worker.main import run_worker


def counts(database) -> tuple[int, int, int]:
    with database.session() as session:
        return tuple(
            session.scalar(select(func.count()).select_from(t)) for t in (Dataset, DatasetTrajectory, Fit)
        )


def test_every_route_needs_a_valid_key(client):
    for response in (
        client.get("/v1/datasets"),
        client.get("/v1/fits", headers={"Authorization": "Bearer nope"}),
    ):
        assert response.status_code == 401
        assert response.headers["content-type"].startswith("application/problem+json")
        assert response.json()["status"] == 401 and response.headers["www-authenticate"] == "Bearer"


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


def test_tenants_see_only_their_own(client, alice, bob, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    fit = client.post(
        "/v1/fits",
        json={"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"]},
        headers=alice,
    ).json()
    assert client.get(f"/v1/datasets/{dataset['id']}", headers=bob).status_code == 404
    assert client.get(f"/v1/fits/{fit['id']}", headers=bob).status_code == 404
    assert client.post(f"/v1/fits/{fit['id']}/cancel", headers=bob).status_code == 404
    assert (
        client.post("/v1/fits", json={"dataset_id": dataset["id"], "layer": "dare"}, headers=bob).status_code
        == 404
    )
    assert client.get("/v1/fits", headers=bob).json()["items"] == []


def test_a_fit_is_queued_run_by_a_worker_and_read_back(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    truth = expert_payload["ground_truth"]
    spec = {
        "dataset_id": dataset["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": {name: truth[name] for name in ("A_bar", "B_bar", "sigma", "Q", "R")},
        "loss": "action",
        "iterations": 6,
    }
    queued = client.post("/v1/fits", json=spec, headers=alice)
    assert queued.status_code == 202, queued.text
    fit = queued.json()
    assert fit["state"] == "queued" and queued.headers["location"] == f"/v1/fits/{fit['id']}"
    assert fit["progress"] == {"iteration": 0, "total": 6}
    assert client.get(f"/v1/fits/{fit['id']}/controller", headers=alice).status_code == 409

    run_worker(settings, once=True)

    done = client.get(f"/v1/fits/{fit['id']}", headers=alice).json()
    assert done["state"] == "succeeded" and done["attempts"] == 1 and done["progress"]["iteration"] == 6
    controller = client.get(f"/v1/fits/{fit['id']}/controller", headers=alice).json()
    assert len(controller["K"]) == 1 and len(controller["K"][0]) == 2
    assert controller["worst_case_cost"] > 0 and controller["validation_cost"] > 0
    assert controller["spectral_radius"] < 1
    # The identification and the baselines are stored and served beside the gain. The synthetic
    # expert's actions are exactly K x: the data do not identify [A, B], and the result says so.
    identification = controller["identification"]
    assert identification["samples"] > 0 and identification["sigma_hat"] > 0
    assert identification["rank"] == 2 and not identification["identifiable"]
    assert any("do not identify [A, B]" in warning for warning in controller["warnings"])
    assert len(identification["D_hat"]) == 3 and controller["D_shrink_factor"] >= 1
    cloning = controller["baselines"]["behaviour_cloning"]
    assert len(cloning["K"][0]) == 2 and 0 <= cloning["action_error"] <= controller["action_error"] + 1
    assert isinstance(controller["warnings"], list) and controller["action_error_on"] == "validation"
    metrics = client.get(f"/v1/fits/{fit['id']}/metrics", headers=alice).json()["items"]
    assert [m["iteration"] for m in metrics] == list(range(1, 7))
    assert client.get("/v1/fits?state=succeeded", headers=alice).json()["items"][0]["id"] == fit["id"]


def test_a_failing_fit_fails_with_its_message_and_the_worker_goes_on(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    truth = expert_payload["ground_truth"]
    known = {name: truth[name] for name in ("A_bar", "B_bar", "sigma", "Q", "R")}
    infeasible = {
        "dataset_id": dataset["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": known,
        "init": {"D": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]},
        "iterations": 3,
    }
    fine = {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
    bad = client.post("/v1/fits", json=infeasible, headers=alice).json()
    good = client.post("/v1/fits", json=fine, headers=alice).json()
    run_worker(settings, once=True)
    failed = client.get(f"/v1/fits/{bad['id']}", headers=alice).json()
    assert failed["state"] == "failed" and "infeasible" in failed["error"]
    assert client.get(f"/v1/fits/{good['id']}", headers=alice).json()["state"] == "succeeded"


def test_cancel_a_queued_fit_and_spec_errors(client, alice, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    spec = {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"]}
    fit = client.post("/v1/fits", json=spec, headers=alice).json()
    assert client.post(f"/v1/fits/{fit['id']}/cancel", headers=alice).json()["state"] == "cancelled"
    # The minimal spec runs: it learns what the layer needs, with the documented defaults.
    response = client.post("/v1/fits", json={"dataset_id": dataset["id"], "layer": "dare"}, headers=alice)
    assert response.status_code == 202
    stored = response.json()["spec"]
    assert stored["learn"] == ["A_bar", "B_bar"] and stored["loss"] == "action"
    assert stored["optimizer"]["name"] == "adam" and stored["confidence"] == 0.95
    wrong_shape = {
        "dataset_id": dataset["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": {"A_bar": [[0.5]], "B_bar": [[1.0]], "sigma": 0.1},
    }
    response = client.post("/v1/fits", json=wrong_shape, headers=alice)
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "known.A_bar"
    response = client.post("/v1/fits", json={"dataset_id": dataset["id"], "layer": "warp"}, headers=alice)
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "layer"
    response = client.post("/v1/fits", json={"layer": "dare"}, headers=alice)
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "dataset_id"


def test_a_body_beyond_the_limit_is_refused(settings, database, alice):
    from fastapi.testclient import TestClient

    from app.main import create_app

    small = settings.model_copy(update={"max_body_bytes": 1000})
    with TestClient(create_app(small, database)) as client:
        big = {"name": "x" * 2000, "trajectories": []}
        response = client.post("/v1/datasets", json=big, headers=alice)
        assert response.status_code == 413 and response.headers["content-type"] == "application/problem+json"
        assert client.get("/v1/datasets", headers=alice).status_code == 200


def test_events_stream_until_the_end_and_the_plot_is_a_png(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    spec = {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    fit = client.post("/v1/fits", json=spec, headers=alice).json()
    run_worker(settings, once=True)
    with client.stream("GET", f"/v1/fits/{fit['id']}/events", headers=alice) as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        text = "".join(response.iter_text())
    events = [block for block in text.split("\n\n") if block]
    assert events[-1].startswith("event: end") and '"state": "succeeded"' in events[-1]
    assert '"iteration": 5' in events[0]
    png = client.get(f"/v1/fits/{fit['id']}/plot.png", headers=alice)
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"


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


def test_keys_are_listed_by_prefix_and_a_revoked_key_is_refused_at_once(client, alice, database):
    from app.core.security import list_keys, revoke_key

    key = alice["Authorization"].removeprefix("Bearer ")
    assert client.get("/v1/datasets", headers=alice).status_code == 200
    with database.session() as session:
        listed = list_keys(session)
        assert [(tenant, prefix) for tenant, prefix, _, revoked in listed] == [("alice", key[:12])]
        assert all(key not in " ".join(map(str, row)) for row in listed)
        revoke_key(session, key[:12])
    assert client.get("/v1/datasets", headers=alice).status_code == 401
