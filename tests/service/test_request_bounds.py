"""What one request may make the service do: tags and filters of a listing (each a 422 naming
the limit past it, and one query whatever the count), and PostgreSQL's statement timeout."""

import socket
import threading
import time

import httpx
import pytest
import uvicorn
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

from app.api.deps import CallerDep
from app.db import Database
from app.main import create_app
from app.services.queries import MOST_FILTERS, MOST_TAGS
from tests.service.conftest import BOTH_DATABASES, POSTGRES_ONLY
from tests.service.processes import free_port, wait_for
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


SLOW_STATEMENTS = {  # a statement that runs for minutes unless it is stopped
    "sqlite": "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c WHERE x < 1000000000)"
    " SELECT count(*) FROM c",
    "postgresql": "SELECT pg_sleep(120)",
}


@BOTH_DATABASES
def test_a_reads_statements_stop_when_its_client_leaves(settings, database, alice):
    # A GET whose query the client stops waiting for: its statement is interrupted (SQLite) or
    # cancelled (PostgreSQL) at once, not run to its end on a connection nobody reads, and the
    # database goes on answering. Through uvicorn, over a socket the client closes.
    started, stopped = threading.Event(), threading.Event()
    app = create_app(settings, database)

    async def slow(caller: CallerDep) -> dict:
        def work(session, tenant):
            started.set()
            try:
                session.execute(text(SLOW_STATEMENTS[database.engine.dialect.name])).all()
            except OperationalError:
                stopped.set()
                raise
            return {}

        return await caller.run(work)

    app.add_api_route("/slow", slow, methods=["GET"])
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    serving = threading.Thread(target=server.run, daemon=True)
    serving.start()
    try:
        wait_for(lambda: server.started, 30, "uvicorn to start")
        client = socket.create_connection(("127.0.0.1", port))
        client.sendall(
            f"GET /slow HTTP/1.1\r\nHost: x\r\nAuthorization: {alice['Authorization']}\r\n\r\n".encode()
        )
        assert started.wait(10), "the statement did not start"
        assert not stopped.wait(1.0)  # it runs while the client waits
        client.close()
        assert stopped.wait(10), "the statement went on after its client left"
        answer = httpx.get(f"http://127.0.0.1:{port}/v1/fits", headers=alice, timeout=10)
        assert answer.status_code == 200
    finally:
        server.should_exit = True
        serving.join(timeout=10)
