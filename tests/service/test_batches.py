"""Batches: sweeps run every combination once, a bad fit refuses the whole batch naming it, cancellation."""

import csv
import io

from sqlalchemy import func, select

from app.metrics import Metric
from app.models import Batch, Dataset, DatasetTrajectory, Fit, FitAttempt, FitState
from app.schemas import BatchSummary, SummaryRow
from app.services import exports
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


def test_a_sweep_over_inline_trajectories_stores_them_once(client, alice, database, expert_payload):
    spec = {"trajectories": expert_payload["trajectories"], "learn": ["A_bar", "B_bar"], "iterations": 3}
    response = client.post(
        "/v1/batches", json={"spec": spec, "sweep": {"seed": list(range(20))}}, headers=alice
    )
    assert response.status_code == 202, response.text
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Dataset)) == 1
        assert session.scalar(select(func.count()).select_from(DatasetTrajectory)) == len(
            spec["trajectories"]
        )
        used = set(session.scalars(select(Fit.dataset_id)))
        (batch,) = session.scalars(select(Batch))
        assert "trajectories" not in batch.request["spec"] and batch.request["sweep"] == {
            "seed": list(range(20))
        }
    assert len(used) == 1 and len(response.json()["fit_ids"]) == 20


def test_a_sweep_that_names_its_data_twice_is_refused(client, alice, database, expert_payload):
    dataset = dataset_id(client, alice, expert_payload)
    trajectories = expert_payload["trajectories"]
    base = {"learn": ["A_bar", "B_bar"], "iterations": 3}
    for body, field in (
        (
            {"spec": base | {"trajectories": trajectories}, "sweep": {"trajectories": [trajectories]}},
            "sweep.trajectories",
        ),
        ({"spec": base | {"trajectories": trajectories, "dataset_id": dataset}}, "fits[0].dataset_id"),
        (
            {"spec": base | {"trajectories": trajectories}, "sweep": {"dataset_id": [dataset]}},
            "fits[0].dataset_id",
        ),
        (
            {"spec": base | {"trajectories": [{"states": [[0.0], [1.0]], "actions": []}]}},
            "spec.trajectories[0].actions",
        ),
    ):
        response = client.post("/v1/batches", json=body, headers=alice)
        assert response.status_code == 422, response.text
        assert [e["field"] for e in response.json()["errors"]] == [field], response.text
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Dataset)) == 1
        assert session.scalar(select(func.count()).select_from(Batch)) == 0


def test_the_summary_csv_writes_text_that_reads_as_a_formula_as_text():
    # Names are the user's: a spreadsheet opening the summary must not run them.
    names = ['=HYPERLINK("http://example.test","x")', "+SUM(1,1)", "@SUM(A1)", "-2+3", "\tcmd", "plain"]
    rows = [
        SummaryRow(
            fit_id=f"fit_{i}",
            name=name,
            state=FitState.SUCCEEDED,
            values={"seed": -i},
            K=[[-0.5]],
            train_loss=0.25,
            validation_loss=None,
            worst_case_cost=None,
            validation_cost=None,
            spectral_radius=0.5,
            duration_seconds=1.0,
            iterations=3,
        )
        for i, name in enumerate(names)
    ]
    summary = BatchSummary(
        batch_id="b", swept=["seed"], best_by=Metric.TRAIN_LOSS, best_fit_id=None, rows=rows
    )
    written = list(csv.reader(io.StringIO(exports.summary_csv(summary))))
    assert [line[1] for line in written[1:]] == ["'" + name for name in names[:-1]] + ["plain"]
    assert [line[3] for line in written[1:]] == [str(-i) for i in range(len(names))]  # numbers as they are
