"""Requests that race over real HTTP, on SQLite and on PostgreSQL: each pair answered as one
request after the other would be (a 404 or 409 for the one that lost), never a 500 and never
two successes of which one is then undone."""

import threading
from collections import Counter
from collections.abc import Callable

import httpx
import pytest
from sqlalchemy import delete, func, select

from app.models import Evaluation, Fit
from tests.service.conftest import BOTH_DATABASES
from worker.main import run_worker

pytestmark = [BOTH_DATABASES, pytest.mark.processes]

TRIES = 30


def at_once(*requests: Callable[[], httpx.Response]) -> list[httpx.Response]:
    """The requests sent together, each from a thread of its own released at the same moment."""
    start = threading.Barrier(len(requests))
    answers: list[httpx.Response | None] = [None] * len(requests)

    def send(i: int) -> None:
        start.wait()
        answers[i] = requests[i]()

    threads = [threading.Thread(target=send, args=(i,)) for i in range(len(requests))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return [answer for answer in answers if answer is not None]


def test_a_fit_queued_while_its_dataset_is_deleted_is_kept_or_refused(service, expert_payload):
    seen = Counter()
    for _ in range(TRIES):
        dataset = service.post("/v1/datasets", json=expert_payload).json()["id"]
        spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
        queued, deleted = at_once(
            lambda: service.post("/v1/fits", json=spec),  # noqa: B023
            lambda: service.delete(f"/v1/datasets/{dataset}"),  # noqa: B023
        )
        seen[(queued.status_code, deleted.status_code)] += 1
        # The fit first (the deletion refused while it is queued or running), or the deletion
        # first (the fit's dataset not found).
        assert (queued.status_code, deleted.status_code) in {(202, 409), (404, 204)}, (
            queued.text,
            deleted.text,
        )
        if queued.status_code == 202:
            assert service.get(f"/v1/fits/{queued.json()['id']}").status_code == 200
            assert service.get(f"/v1/datasets/{dataset}").status_code == 200
    assert sum(seen.values()) == TRIES


def test_two_changes_of_a_fits_tags_at_once_leave_one_of_them(service, expert_payload):
    dataset = service.post("/v1/datasets", json=expert_payload).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
    fit = service.post("/v1/fits", json=spec | {"tags": ["old"]}).json()["id"]
    for i in range(TRIES):
        first, second = ["a", "shared", f"x{i}"], ["b", "shared", f"y{i}"]
        answers = at_once(
            lambda: service.patch(f"/v1/fits/{fit}", json={"tags": first}),  # noqa: B023
            lambda: service.patch(f"/v1/fits/{fit}", json={"tags": second}),  # noqa: B023
        )
        assert [a.status_code for a in answers] == [200, 200], [a.text for a in answers]
        assert service.get(f"/v1/fits/{fit}").json()["tags"] in (sorted(first), sorted(second))


def test_a_change_racing_a_deletion_is_applied_first_or_not_found(service, expert_payload):
    dataset = service.post("/v1/datasets", json=expert_payload).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
    batch = service.post("/v1/batches", json={"spec": spec, "sweep": {"seed": list(range(TRIES))}}).json()
    for fit in batch["fit_ids"]:  # finished first: a running fit's deletion is refused
        while service.get(f"/v1/fits/{fit}").json()["state"] in ("queued", "running"):
            pass
        changed, deleted = at_once(
            lambda: service.patch(f"/v1/fits/{fit}", json={"name": "renamed", "tags": ["t"]}),  # noqa: B023
            lambda: service.delete(f"/v1/fits/{fit}"),  # noqa: B023
        )
        assert changed.status_code in (200, 404) and deleted.status_code == 204, (changed.text, deleted.text)
        assert service.get(f"/v1/fits/{fit}").status_code == 404


def test_an_evaluation_of_a_fit_deleted_meanwhile_is_not_found_and_not_kept(
    client, alice, database, expert_payload
):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    spec = {"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
    fit = client.post("/v1/fits", json=spec, headers=alice).json()["id"]
    run_worker(client.app.state.settings, once=True)
    evaluator = client.app.state.evaluations
    evaluate = evaluator.run

    async def deleting_the_fit_first(model, tenant_id):  # the fit deleted while its numbers are worked out
        result = await evaluate(model, tenant_id)
        with database.session() as session:
            session.execute(delete(Fit).where(Fit.id == fit))
            session.commit()
        return result

    evaluator.run = deleting_the_fit_first
    answer = client.post("/v1/evaluations", json={"fit_id": fit}, headers=alice)
    assert answer.status_code == 404 and answer.json()["errors"][0]["field"] == "fit_id", answer.text
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Evaluation)) == 0
