"""A batch's fits claimed and trained together (docs/queue.md, "Groups"), on SQLite and on
PostgreSQL: who is claimed with whom, each fit's result the one it has alone, and, with a
worker as a process, one fit of a group cancelled (a worker killed mid-group: test_workers)."""

import threading

import pytest
from sqlalchemy import select
from sqlalchemy.exc import DataError, OperationalError

from app import fit_queue
from app.models import Fit, FitAttempt, FitState
from tests.service.conftest import BOTH_DATABASES
from tests.service.processes import robust_sweep, start_worker, stop, wait_for
from worker.main import run_group, run_worker

pytestmark = BOTH_DATABASES


def dare_batch(client, headers, payload, sweep: dict, layer="dare", iterations=6) -> dict:
    dataset = client.post("/v1/datasets", json=payload, headers=headers).json()["id"]
    spec = {"dataset_id": dataset, "layer": layer, "iterations": iterations}
    batch = client.post("/v1/batches", json={"spec": spec, "sweep": sweep}, headers=headers)
    assert batch.status_code == 202, batch.text
    return batch.json() | {"dataset_id": dataset}


def test_a_claim_takes_the_fits_of_the_leaders_batch_that_can_be_trained_with_it(
    client, alice, database, expert_payload
):
    first = dare_batch(client, alice, expert_payload, {"seed": [0, 1, 2, 3, 4]})
    other_layer = dare_batch(client, alice, expert_payload, {"seed": [0, 1]}, layer="lmi")
    single = client.post(
        "/v1/fits", json={"dataset_id": first["dataset_id"], "layer": "dare"}, headers=alice
    ).json()["id"]
    with database.session() as session:
        group = fit_queue.claim_group(session, "w1", lease_seconds=60, size=3)
        assert [f.id for f in group] == first["fit_ids"][:3]
        assert {f.state for f in group} == {"running"} and {f.worker_id for f in group} == {"w1"}
        rest = fit_queue.claim_group(session, "w2", lease_seconds=60, size=16)
        assert [f.id for f in rest] == first["fit_ids"][3:]
        # Another layer's fits are a group of their own; a fit outside a batch runs alone.
        assert [f.id for f in fit_queue.claim_group(session, "w3", 60, 16)] == other_layer["fit_ids"]
        assert [f.id for f in fit_queue.claim_group(session, "w4", 60, 16)] == [single]
        assert fit_queue.claim_group(session, "w5", 60, 16) == []
        attempts = session.scalars(select(FitAttempt).order_by(FitAttempt.fit_id)).all()
    assert len(attempts) == 5 + 2 + 1 and all(a.attempt == 1 for a in attempts)


def test_progress_renews_each_fit_of_a_group_and_answers_for_each(client, alice, database, expert_payload):
    batch = dare_batch(client, alice, expert_payload, {"seed": [0, 1, 2]})
    kept, cancelled, lost = batch["fit_ids"]
    with database.session() as session:
        fit_queue.claim_group(session, "w1", lease_seconds=60, size=3)
        session.get(Fit, cancelled).cancel_requested = True
        session.get(Fit, lost).worker_id = "someone else"
        session.commit()
        metric = {"iteration": 1, "train_loss": 0.5, "validation_loss": None, "model_losses": {}}
        progress = {fit_id: fit_queue.Progress(1, [metric], "training") for fit_id in batch["fit_ids"]}
        verdicts = fit_queue.report_progress(session, "w1", 60, progress)
        assert verdicts == {kept: "continue", cancelled: "cancel", lost: "lost"}
        assert session.get(Fit, kept).iteration == 1 and session.get(Fit, lost).iteration == 0


@pytest.mark.parametrize("layer", ["dare", "robust"])
def test_a_fit_in_a_batch_is_the_same_fit_as_alone_to_the_last_bit(
    client, alice, settings, database, expert_payload, layer
):
    """The same specs submitted one by one and as one batch (trained as one group): every
    controller (gain, parameters, candidates, certificate, warnings) and every metric equal."""
    optimizers = [{"name": "adam", "lr": lr} for lr in (0.003, 0.03, 0.1)]
    batch = dare_batch(client, alice, expert_payload, {"seed": [0, 1], "optimizer": optimizers}, layer=layer)
    specs = client.get(f"/v1/batches/{batch['id']}", headers=alice).json()
    alone = []
    for fit_id in batch["fit_ids"]:
        spec = client.get(f"/v1/fits/{fit_id}", headers=alice).json()["spec"]
        queued = client.post("/v1/fits", json=spec | {"dataset_id": batch["dataset_id"]}, headers=alice)
        alone.append(queued.json()["id"])
    run_worker(settings.model_copy(update={"group_size": 16}), once=True)
    with database.session() as session:
        claims = {
            a.started_at
            for a in session.scalars(select(FitAttempt).where(FitAttempt.fit_id.in_(batch["fit_ids"])))
        }
    assert len(claims) == 1, specs  # the batch's fits were claimed, and trained, together
    for grouped, lone in zip(batch["fit_ids"], alone, strict=True):
        together, by_itself = (
            client.get(f"/v1/fits/{f}/controller", headers=alice).json() for f in (grouped, lone)
        )
        assert together.pop("fit_id") == grouped and by_itself.pop("fit_id") == lone
        assert together == by_itself
        metrics = [
            client.get(f"/v1/fits/{f}/metrics", headers=alice).json()["items"] for f in (grouped, lone)
        ]
        assert metrics[0] == metrics[1] and len(metrics[0]) == 6


@pytest.mark.processes
def test_one_fit_of_a_running_group_cancelled_stops_alone(client, alice, settings, database, expert_payload):
    batch = robust_sweep(client, alice, expert_payload, seeds=3, iterations=400)
    cancelled, *others = batch["fit_ids"]
    worker = start_worker(settings, RLQR_PROGRESS_INTERVAL_SECONDS="0.2")
    try:
        wait_for(
            lambda: client.get(f"/v1/fits/{cancelled}", headers=alice).json()["progress"]["iteration"] >= 2,
            120,
            "the group to run a few iterations",
        )
        assert client.post(f"/v1/fits/{cancelled}/cancel", headers=alice).status_code == 200
        wait_for(
            lambda: all(
                client.get(f"/v1/fits/{f}", headers=alice).json()["state"] in ("succeeded", "cancelled")
                for f in batch["fit_ids"]
            ),
            300,
            "the group to end",
        )
    finally:
        stop(worker)
    ended = {f: client.get(f"/v1/fits/{f}", headers=alice).json() for f in batch["fit_ids"]}
    assert ended[cancelled]["state"] == "cancelled" and ended[cancelled]["progress"]["iteration"] < 400
    assert client.get(f"/v1/fits/{cancelled}/controller", headers=alice).json()["partial"] is True
    assert [ended[f]["state"] for f in others] == ["succeeded", "succeeded"]
    assert [ended[f]["progress"]["iteration"] for f in others] == [400, 400]


def test_a_stopping_worker_gives_every_fit_of_its_group_back(
    client, alice, settings, database, expert_payload
):
    batch = dare_batch(client, alice, expert_payload, {"seed": [0, 1, 2]}, iterations=50)
    with database.session() as session:
        claimed = [fit.id for fit in fit_queue.claim_group(session, "w1", lease_seconds=60, size=3)]
    stopping = threading.Event()
    stopping.set()  # SIGTERM before the first iteration: each fit stops after it
    outcomes = run_group(database, settings, claimed, "w1", stopping)
    assert outcomes == dict.fromkeys(batch["fit_ids"], "released")
    with database.session() as session:
        fits = [session.get(Fit, fit_id) for fit_id in batch["fit_ids"]]
        assert [(f.state, f.worker_id) for f in fits] == [("queued", None)] * 3
        attempts = session.scalars(select(FitAttempt)).all()
    assert sorted(a.outcome for a in attempts) == ["released"] * 3


def test_a_result_the_database_cannot_take_fails_none_of_the_group(
    client, alice, settings, database, expert_payload, monkeypatch
):
    """The database away as the first fit of a group to end is stored (the worker told to stop
    meanwhile, so that it gives up retrying): the error goes up to the worker loop, and the
    other fits stay running under their leases, to be queued again when they run out; none is
    marked failed."""
    batch = dare_batch(client, alice, expert_payload, {"iterations": [1, 50, 51]})
    first = batch["fit_ids"][0]
    with database.session() as session:
        claimed = [fit.id for fit in fit_queue.claim_group(session, "w1", lease_seconds=60, size=3)]
    stopping = threading.Event()
    finish_all = fit_queue.finish_all

    def away_for_the_first(session, worker_id, endings):
        if any(e.fit_id == first for e in endings):
            stopping.set()
            raise OperationalError("UPDATE fits", {}, Exception("the database is away"))
        return finish_all(session, worker_id, endings)

    monkeypatch.setattr(fit_queue, "finish_all", away_for_the_first)
    monkeypatch.setattr("worker.main.MAX_BACKOFF_SECONDS", 0.0)
    with pytest.raises(OperationalError):
        run_group(database, settings, claimed, "w1", stopping)
    with database.session() as session:
        assert [session.get(Fit, f).state for f in batch["fit_ids"]] == ["running"] * 3


def test_fits_that_end_together_are_stored_in_one_transaction_each_checked(
    client, alice, database, expert_payload
):
    batch = dare_batch(client, alice, expert_payload, {"seed": [0, 1, 2]})
    done, cancelled, lost = batch["fit_ids"]
    with database.session() as session:
        fit_queue.claim_group(session, "w1", lease_seconds=60, size=3)
        session.get(Fit, lost).worker_id = "someone else"
        session.commit()
        metric = {"iteration": 1, "train_loss": 0.5, "validation_loss": None, "model_losses": {}}
        endings = [
            fit_queue.Ending(done, FitState.FAILED, error="its own failure", metrics=(metric,)),
            fit_queue.Ending(cancelled, FitState.CANCELLED),
            fit_queue.Ending(lost, FitState.FAILED, error="not mine to end"),
        ]
        assert fit_queue.finish_all(session, "w1", endings) == [True, True, False]
        states = [(f.state, f.error, f.iteration) for f in (session.get(Fit, i) for i in batch["fit_ids"])]
    assert states == [("failed", "its own failure", 1), ("cancelled", None, 0), ("running", None, 0)]


def test_a_result_refused_for_good_fails_its_fit_alone_and_the_others_are_stored(
    client, alice, settings, database, expert_payload, monkeypatch
):
    batch = dare_batch(client, alice, expert_payload, {"seed": [0, 1, 2]}, iterations=2)
    refused = batch["fit_ids"][1]
    finish_all = fit_queue.finish_all

    def refusing_one(session, worker_id, endings):
        if any(e.fit_id == refused and e.state == FitState.SUCCEEDED for e in endings):
            raise DataError("INSERT INTO fit_results ...", None, ValueError("a value out of range"))
        return finish_all(session, worker_id, endings)

    monkeypatch.setattr(fit_queue, "finish_all", refusing_one)
    run_worker(settings.model_copy(update={"group_size": 3}), poll_seconds=0.0, once=True)
    ended = [client.get(f"/v1/fits/{f}", headers=alice).json() for f in batch["fit_ids"]]
    assert [(f["state"], f["attempts"]) for f in ended] == [("succeeded", 1), ("failed", 1), ("succeeded", 1)]
    assert ended[1]["error"] == "the result could not be stored: a value out of range"


def test_a_fit_of_the_batch_at_another_priority_is_not_claimed_with_the_leader(
    client, alice, database, expert_payload
):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    fits = [
        {"dataset_id": dataset, "layer": "dare", "seed": seed, "priority": p}
        for seed, p in enumerate((5, 5, 0))
    ]
    batch = client.post("/v1/batches", json={"fits": fits}, headers=alice).json()
    urgent = client.post(
        "/v1/fits", json={"dataset_id": dataset, "layer": "dare", "priority": 1}, headers=alice
    )
    with database.session() as session:
        assert [f.id for f in fit_queue.claim_group(session, "w1", 60, 16)] == batch["fit_ids"][:2]
        assert [f.id for f in fit_queue.claim_group(session, "w2", 60, 16)] == [urgent.json()["id"]]
        assert [f.id for f in fit_queue.claim_group(session, "w3", 60, 16)] == batch["fit_ids"][2:]
