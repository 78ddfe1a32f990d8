"""What one request may make the service do: tags and filters of a listing (each a 422 naming
the limit past it, and one query whatever the count), and PostgreSQL's statement timeout."""

import time

import pytest
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

from app.db import Database
from app.services.queries import MOST_FILTERS, MOST_TAGS
from tests.service.conftest import BOTH_DATABASES, POSTGRES_ONLY
from tests.service.test_dashboard import sign_in


@BOTH_DATABASES
def test_the_most_tags_a_fit_carries_find_it_fast_and_more_are_refused(client, alice, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    tags = [f"t{i:02d}" for i in range(MOST_TAGS)]
    spec = {"dataset_id": dataset, "layer": "dare", "iterations": 3}
    every = client.post("/v1/fits", json=spec | {"tags": tags}, headers=alice).json()["id"]
    all_but_one = client.post("/v1/fits", json=spec | {"tags": tags[:-1]}, headers=alice).json()["id"]
    batch = client.post(
        "/v1/batches", json={"spec": spec, "sweep": {"seed": [0]}, "tags": tags}, headers=alice
    ).json()["id"]

    def found(route: str, asked: list[str]) -> tuple[int, list[str] | dict]:
        query = "&".join(f"tag={t}" for t in asked)
        answer = client.get(f"{route}?{query}", headers=alice)
        body = answer.json()
        return answer.status_code, [
            item["id"] for item in body["items"]
        ] if answer.status_code == 200 else body

    started = time.monotonic()
    assert found("/v1/fits", tags) == (200, [every])
    assert found("/v1/fits", tags[:-1]) == (200, [every, all_but_one])
    assert found("/v1/fits", [tags[0]] * 1_000) == (200, [every, all_but_one])  # a tag repeated counts once
    assert found("/v1/batches", tags) == (200, [batch])
    assert time.monotonic() - started < 30  # each in one query (200 tags took PostgreSQL over 40 s)
    for route in ("/v1/fits", "/v1/batches"):
        status, problem = found(route, [f"u{i}" for i in range(MOST_TAGS + 1)])
        assert status == 422 and problem["errors"][0]["field"] == "tag", problem
        assert f"at most {MOST_TAGS} tags" in problem["detail"]
    sign_in(client, alice)
    page = client.get("/", params={"tags": ",".join(f"u{i}" for i in range(MOST_TAGS + 1))})
    assert page.status_code == 422 and f"at most {MOST_TAGS} tags" in page.text
    page = client.get("/batches", params={"tags": ",".join(tags)})
    assert page.status_code == 200 and batch in page.text


@BOTH_DATABASES
def test_more_filters_than_the_most_are_refused_naming_the_field(client, alice):
    within = client.get("/v1/fits", params={"filter": ["spec.seed >= 0"] * MOST_FILTERS}, headers=alice)
    assert within.status_code == 200, within.text
    past = client.get("/v1/fits", params={"filter": ["spec.seed >= 0"] * (MOST_FILTERS + 1)}, headers=alice)
    assert past.status_code == 422 and past.json()["errors"][0]["field"] == "filter"
    assert f"at most {MOST_FILTERS} filters" in past.json()["detail"]


@POSTGRES_ONLY
def test_a_statement_past_the_timeout_is_cancelled_by_postgresql(database_url):
    database = Database(database_url, statement_timeout_seconds=0.2)
    started = time.monotonic()
    with database.session() as session, pytest.raises(OperationalError, match="statement timeout"):
        session.execute(text("SELECT pg_sleep(5)"))
    assert time.monotonic() - started < 4
    with database.session() as session:  # the connection is fit for the next statement
        assert session.execute(text("SELECT 1")).scalar() == 1
    database.engine.dispose()
