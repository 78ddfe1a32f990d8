"""The service as a run tracker: labels, filters and sorts, batch listings and summaries, exports,
stored evaluations, and what cancelled and failed fits keep."""

import csv
import io
import json

import numpy as np
import pytest
import scipy.io
from sqlalchemy import select

from app import fit_queue
from app.models import Evaluation, FitMetric, FitState
from tests.service.conftest import BOTH_DATABASES
from worker.main import run_worker


def double_integrator(steps: int = 30, runs: int = 6, seed: int = 0) -> dict:
    """Demonstrations of an LQR expert on a double integrator (dt = 0.1), with small noise."""
    dt = 0.1
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt**2], [dt]])
    P = np.eye(2)
    for _ in range(500):  # the DARE by value iteration: enough for this small system
        K = -np.linalg.solve(np.eye(1) + B.T @ P @ B, B.T @ P @ A)
        P = np.eye(2) + A.T @ P @ (A + B @ K)
    generator = np.random.default_rng(seed)
    trajectories = []
    for _ in range(runs):
        x = generator.normal(size=2)
        states, actions = [x.tolist()], []
        for _ in range(steps):
            u = K @ x
            x = A @ x + B @ u + 0.01 * generator.normal(size=2)
            states.append(x.tolist())
            actions.append(u.tolist())
        trajectories.append({"states": states, "actions": actions})
    return {"name": "double integrator", "trajectories": trajectories}


@pytest.fixture
def dataset_id(client, alice):
    response = client.post("/v1/datasets", json=double_integrator(), headers=alice)
    assert response.status_code == 201, response.text
    return response.json()["id"]


@BOTH_DATABASES
def test_fits_carry_labels_and_are_found_by_tag_filter_and_sort(client, alice, bob, settings, dataset_id):
    def submit(**fields) -> dict:
        body = {"dataset_id": dataset_id, "layer": "dare", "iterations": 4} | fields
        response = client.post("/v1/fits", json=body, headers=alice)
        assert response.status_code == 202, response.text
        return response.json()

    slow = submit(name="slow", tags=["sweep-a", "lr", "lr"], notes="lr 1e-3", optimizer={"lr": 0.001})
    fast = submit(name="fast", tags=["sweep-a"], optimizer={"lr": 0.05}, seed=3)
    other = submit(tags=["other"])
    assert slow["name"] == "slow" and slow["tags"] == ["lr", "sweep-a"] and slow["notes"] == "lr 1e-3"
    assert other["name"] is None and other["notes"] == "" and other["spec"]["optimizer"]["lr"] == 0.01

    def listed(query: str, headers=alice) -> list[str]:
        response = client.get(f"/v1/fits?{query}", headers=headers)
        assert response.status_code == 200, response.text
        return [f["id"] for f in response.json()["items"]]

    assert listed("tag=sweep-a") == [slow["id"], fast["id"]]
    assert listed("tag=sweep-a&tag=lr") == [slow["id"]]
    assert listed("tag=sweep-a", headers=bob) == []
    assert listed("sort=name") == [fast["id"], slow["id"], other["id"]]  # no name: last
    assert listed("sort=-created_at") == [other["id"], fast["id"], slow["id"]]
    assert listed("filter=spec.optimizer.lr%3E%3D0.01") == [fast["id"], other["id"]]
    assert listed("filter=spec.seed%3D3") == [fast["id"]]
    assert listed("filter=spec.layer%3Ddare&filter=spec.optimizer.lr%3C0.01") == [slow["id"]]
    assert listed("sort=-spec.optimizer.lr&page_size=2") == [fast["id"], other["id"]]
    # created_at against a time, by any operator; anything else is a 422 naming the filter.
    created = fast["created_at"].replace("+00:00", "Z")
    assert listed(f"filter=created_at%3E%3D{created}") == [fast["id"], other["id"]]
    assert listed(f"filter=created_at%3C{created}") == [slow["id"]]
    assert listed("filter=created_at%3C2000-01-01") == []
    for word in ("0", "yesterday", "-364864"):
        refused = client.get(f"/v1/fits?filter=created_at%21%3D{word}", headers=alice)
        assert refused.status_code == 422 and refused.json()["errors"][0]["field"] == "filter", refused.text

    # Labels change in any state; the fields not given stay.
    renamed = client.patch(f"/v1/fits/{other['id']}", json={"name": "baseline", "tags": ["b"]}, headers=alice)
    assert renamed.status_code == 200 and renamed.json()["name"] == "baseline"
    assert renamed.json()["tags"] == ["b"] and renamed.json()["notes"] == ""
    cleared = client.patch(f"/v1/fits/{other['id']}", json={"name": None}, headers=alice).json()
    assert cleared["name"] is None and cleared["tags"] == ["b"]
    assert client.patch(f"/v1/fits/{other['id']}", json={"name": "x"}, headers=bob).status_code == 404

    run_worker(settings, once=True)
    # Final metrics: the filter and the sort read the last iteration's losses and the result.
    by_loss = listed("sort=train_loss")
    assert sorted(by_loss) == sorted([slow["id"], fast["id"], other["id"]])
    losses = {
        fit_id: client.get(f"/v1/fits/{fit_id}/metrics", headers=alice).json()["items"][-1]["train_loss"]
        for fit_id in by_loss
    }
    assert [losses[fit_id] for fit_id in by_loss] == sorted(losses.values())
    threshold = sorted(losses.values())[1]
    assert set(listed(f"filter=train_loss%3C%3D{threshold}")) == {
        fit_id for fit_id, loss in losses.items() if loss <= threshold
    }
    costs = {
        f: client.get(f"/v1/fits/{f}/controller", headers=alice).json()["worst_case_cost"] for f in by_loss
    }
    assert listed("filter=worst_case_cost%3E1e300") == []
    assert set(listed("filter=worst_case_cost%3E0")) == {f for f, cost in costs.items() if cost is not None}
    assert len(listed("filter=spectral_radius%3C1")) == 3
    done = client.get(f"/v1/fits/{slow['id']}", headers=alice).json()
    assert done["duration_seconds"] > 0 and done["progress"]["iteration"] == 4
    planned = submit(layer="finite_horizon", horizon=5)  # a number of the spec that may be null
    assert listed("filter=spec.horizon%3D5") == [planned["id"]] and listed("filter=spec.horizon%3E5") == []


@BOTH_DATABASES
def test_batches_are_listed_labelled_and_summarised_with_their_best_fit(
    client, alice, bob, settings, dataset_id
):
    spec = {"dataset_id": dataset_id, "layer": "dare", "iterations": 3}
    sweep = client.post(
        "/v1/batches",
        json={
            "spec": spec,
            "sweep": {"seed": [0, 1], "optimizer": [{"lr": 0.001}, {"lr": 0.05}]},
            "name": "lr sweep",
            "tags": ["sweeps"],
        },
        headers=alice,
    )
    assert sweep.status_code == 202, sweep.text
    explicit = client.post(
        "/v1/batches", json={"fits": [spec, spec | {"layer": "lmi"}]}, headers=alice
    ).json()
    sweep_id = sweep.json()["id"]

    page = client.get("/v1/batches?page_size=1", headers=alice).json()
    assert [b["id"] for b in page["items"]] == [sweep_id] and page["next_page_token"]
    following = client.get(
        f"/v1/batches?page_size=1&page_token={page['next_page_token']}", headers=alice
    ).json()
    assert [b["id"] for b in following["items"]] == [explicit["id"]] and following["next_page_token"] is None
    first = page["items"][0]
    assert first["name"] == "lr sweep" and first["tags"] == ["sweeps"] and first["fit_count"] == 4
    assert first["counts"] == {"queued": 4, "running": 0, "succeeded": 0, "failed": 0, "cancelled": 0}
    assert [b["id"] for b in client.get("/v1/batches?tag=sweeps", headers=alice).json()["items"]] == [
        sweep_id
    ]
    assert [b["id"] for b in client.get("/v1/batches?sort=-created_at", headers=alice).json()["items"]] == [
        explicit["id"],
        sweep_id,
    ]
    assert client.get("/v1/batches", headers=bob).json()["items"] == []
    patched = client.patch(f"/v1/batches/{sweep_id}", json={"notes": "two seeds"}, headers=alice).json()
    assert patched["notes"] == "two seeds" and patched["name"] == "lr sweep"

    # A sweep's fits are named for their values.
    fits = client.get(f"/v1/batches/{sweep_id}", headers=alice).json()["fits"]
    assert sorted(f["name"] for f in fits) == [
        f"optimizer.lr={lr} seed={seed}" for lr in (0.001, 0.05) for seed in (0, 1)
    ]

    run_worker(settings, once=True)
    summary = client.get(f"/v1/batches/{sweep_id}/summary?best_by=train_loss", headers=alice)
    assert summary.status_code == 200, summary.text
    summary = summary.json()
    assert summary["swept"] == ["seed", "optimizer.lr"] and summary["best_by"] == "train_loss"
    rows = summary["rows"]
    assert sorted((r["values"]["seed"], r["values"]["optimizer.lr"]) for r in rows) == [
        (0, 0.001),
        (0, 0.05),
        (1, 0.001),
        (1, 0.05),
    ]
    for row in rows:
        metrics = client.get(f"/v1/fits/{row['fit_id']}/metrics", headers=alice).json()["items"]
        controller = client.get(f"/v1/fits/{row['fit_id']}/controller", headers=alice).json()
        assert row["train_loss"] == metrics[-1]["train_loss"] and row["K"] == controller["K"]
        assert row["spectral_radius"] == controller["spectral_radius"] and row["iterations"] == 3
        assert row["state"] == "succeeded" and row["duration_seconds"] > 0
    assert summary["best_fit_id"] == min(rows, key=lambda r: r["train_loss"])["fit_id"]

    text = client.get(f"/v1/batches/{sweep_id}/summary?format=csv&best_by=train_loss", headers=alice)
    assert text.headers["content-type"].startswith("text/csv")
    table = list(csv.DictReader(io.StringIO(text.text)))
    assert [r["fit_id"] for r in table] == [r["fit_id"] for r in rows]
    assert [r["best"] for r in table].count("True") == 1
    assert (
        json.loads(table[0]["K"]) == rows[0]["K"] and float(table[0]["train_loss"]) == rows[0]["train_loss"]
    )

    # An explicit batch's swept fields are those its fits differ in.
    assert client.get(f"/v1/batches/{explicit['id']}/summary", headers=alice).json()["swept"] == ["layer"]
    assert client.get(f"/v1/batches/{sweep_id}/summary", headers=bob).status_code == 404


def test_a_controller_exports_as_npz_mat_and_json(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    fit = client.post(
        "/v1/fits", json={"dataset_id": dataset, "layer": "robust", "iterations": 2}, headers=alice
    ).json()
    run_worker(settings, once=True)
    url = f"/v1/fits/{fit['id']}/controller"
    controller = client.get(url, headers=alice).json()
    assert controller["partial"] is False

    npz = client.get(f"{url}?format=npz", headers=alice)
    assert npz.status_code == 200 and "attachment" in npz.headers["content-disposition"]
    arrays = np.load(io.BytesIO(npz.content))
    for name in ("K", "A_bar", "B_bar", "D", "Q", "R"):
        assert arrays[name].dtype == np.float64
        np.testing.assert_array_equal(arrays[name], np.array(controller[name]))
    assert float(arrays["sigma"]) == controller["sigma"] and not bool(arrays["partial"])

    mat = scipy.io.loadmat(io.BytesIO(client.get(f"{url}?format=mat", headers=alice).content))
    np.testing.assert_array_equal(mat["K"], np.array(controller["K"]))
    np.testing.assert_array_equal(mat["D"], np.array(controller["D"]))
    assert float(mat["worst_case_cost"].squeeze()) == controller["worst_case_cost"]
    assert str(mat["layer"][0]) == "robust"

    as_file = client.get(f"{url}?format=json", headers=alice)
    assert json.loads(as_file.content) == controller


def test_finished_fits_cannot_be_cancelled_and_failed_ones_keep_their_progress(
    client, alice, settings, database, dataset_id
):
    fit = client.post(
        "/v1/fits", json={"dataset_id": dataset_id, "layer": "dare", "iterations": 2}, headers=alice
    )
    fit_id = fit.json()["id"]
    run_worker(settings, once=True)
    refused = client.post(f"/v1/fits/{fit_id}/cancel", headers=alice)
    assert refused.status_code == 409 and "succeeded" in refused.json()["detail"]

    # A fit that fails after reporting some iterations keeps how far it got.
    failing = client.post("/v1/fits", json={"dataset_id": dataset_id, "iterations": 50}, headers=alice).json()
    with database.session() as session:
        claimed = fit_queue.claim(session, "test-worker", 30)
        assert claimed is not None and claimed.id == failing["id"]
    metrics = [
        {"iteration": i, "train_loss": 1.0 / i, "validation_loss": None, "model_losses": {}}
        for i in (1, 2, 3)
    ]
    with database.session() as session:
        ending = fit_queue.Ending(failing["id"], FitState.FAILED, error="boom", metrics=tuple(metrics))
        assert fit_queue.finish_all(session, "test-worker", [ending]) == [True]
    failed = client.get(f"/v1/fits/{failing['id']}", headers=alice).json()
    assert failed["state"] == "failed" and failed["progress"] == {"iteration": 3, "total": 50, "phase": None}
    assert client.post(f"/v1/fits/{failing['id']}/cancel", headers=alice).status_code == 409
    with database.session() as session:
        assert len(session.scalars(select(FitMetric).where(FitMetric.fit_id == failing["id"])).all()) == 3


def test_evaluations_of_a_fit_take_its_controller_and_are_kept(client, alice, bob, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    fit = client.post(
        "/v1/fits", json={"dataset_id": dataset, "layer": "robust", "iterations": 2}, headers=alice
    ).json()
    early = client.post("/v1/evaluations", json={"fit_id": fit["id"]}, headers=alice)
    assert early.status_code == 409  # no controller yet
    run_worker(settings, once=True)
    controller = client.get(f"/v1/fits/{fit['id']}/controller", headers=alice).json()

    of_fit = client.post("/v1/evaluations", json={"fit_id": fit["id"]}, headers=alice)
    assert of_fit.status_code == 200, of_fit.text
    of_fit = of_fit.json()
    assert of_fit["fit_id"] == fit["id"] and of_fit["request"]["K"] == controller["K"]
    assert of_fit["request"]["D"] == controller["D"] and of_fit["request"]["sigma"] == controller["sigma"]
    # The certificate of the fit's own gain over its own set is the worst-case cost it reported.
    assert of_fit["worst_case_bound"] == pytest.approx(controller["worst_case_cost"], rel=1e-3)

    # On another model: the fit's gain on the true system, without D.
    truth = expert_payload["ground_truth"]
    on_truth = client.post(
        "/v1/evaluations", json={"fit_id": fit["id"], "A": truth["A_bar"], "B": truth["B_bar"]}, headers=alice
    ).json()
    assert on_truth["worst_case_bound"] is None and on_truth["request"]["A"] == truth["A_bar"]
    unrelated = client.post(
        "/v1/evaluations",
        json={
            "K": controller["K"],
            "A": truth["A_bar"],
            "B": truth["B_bar"],
            "Q": controller["Q"],
            "R": controller["R"],
        },
        headers=alice,
    ).json()
    # sigma defaults to 1 without a fit: the stationary cost scales with sigma^2.
    assert unrelated["fit_id"] is None and unrelated["request"]["sigma"] == 1.0
    assert unrelated["stationary_cost"] == pytest.approx(
        on_truth["stationary_cost"] / controller["sigma"] ** 2
    )

    listed = client.get(f"/v1/evaluations?fit_id={fit['id']}", headers=alice).json()["items"]
    assert [e["id"] for e in listed] == [of_fit["id"], on_truth["id"]]
    assert len(client.get("/v1/evaluations", headers=alice).json()["items"]) == 3
    assert client.get(f"/v1/evaluations/{of_fit['id']}", headers=alice).json() == of_fit
    assert client.get(f"/v1/evaluations/{of_fit['id']}", headers=bob).status_code == 404
    assert client.post("/v1/evaluations", json={"fit_id": fit["id"]}, headers=bob).status_code == 404

    # They go with their fit.
    assert client.delete(f"/v1/fits/{fit['id']}", headers=alice).status_code == 204
    assert [e["id"] for e in client.get("/v1/evaluations", headers=alice).json()["items"]] == [
        unrelated["id"]
    ]


def test_a_spec_learning_what_its_layer_does_not_use_is_refused(client, alice, dataset_id):
    for layer, learn in (
        ("dare", ["A_bar", "D"]),
        ("lmi", ["D"]),
        ("robust", ["sigma"]),
        ("finite_horizon", ["D"]),
    ):
        response = client.post(
            "/v1/fits", json={"dataset_id": dataset_id, "layer": layer, "learn": learn}, headers=alice
        )
        assert response.status_code == 422, (layer, learn, response.text)
        assert [e["field"] for e in response.json()["errors"]] == ["learn"]
        assert "does not depend on" in response.json()["detail"]


def test_evaluation_rows_are_kept_with_what_was_evaluated(client, alice, database):
    body = {"K": [[-0.5, -1.0]], "A": [[1.0, 0.1], [0.0, 1.0]], "B": [[0.005], [0.1]], "sigma": 0.1}
    answer = client.post("/v1/evaluations", json=body, headers=alice).json()
    with database.session() as session:
        row = session.get(Evaluation, answer["id"])
        assert row.request["A"] == body["A"] and row.request["sigma"] == 0.1 and row.fit_id is None
        assert row.result["spectral_radius"] == answer["spectral_radius"]
