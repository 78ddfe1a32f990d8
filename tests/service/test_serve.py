"""`rlqr serve` as it runs: the app each API process builds; with --with-worker, the API and a
worker supervised (a dead worker restarted, both stopped with the API or with serve); the
HTTP server's guards against clients that never finish their request head."""

import asyncio
import contextlib
import gc
import logging
import os
import signal
import socket
import time

import httpx
import pytest
from sqlalchemy import select

from app.db import Database
from app.main import served_app
from app.models import FitAttempt
from tests.service.processes import (
    children,
    command_line,
    gone,
    long_robust_fit,
    short_fit,
    start_serve,
    wait_for,
)


def test_the_served_app_leaves_its_start_up_objects_out_of_garbage_collection():
    handlers = logging.getLogger().handlers[:]
    gc.unfreeze()
    try:
        served_app()
        frozen = gc.get_freeze_count()
    finally:
        gc.unfreeze()
        logging.getLogger().handlers[:] = handlers
    assert frozen > 100_000  # torch, SQLAlchemy, FastAPI and the app: a 150 ms full collection


class Supervised:
    """`rlqr serve --with-worker`, and the pids of its two children as they come and go."""

    def __init__(self, directory, *arguments: str):
        self.log_path = directory / "serve.log"
        with open(self.log_path, "w") as log:
            self.served = start_serve(directory, "--with-worker", *arguments, log=log)
        self.database_url = f"sqlite:///{directory / 'rlqr.db'}"
        self.seen: set[int] = set()

    def roles(self) -> dict[str, int]:
        """{"api": pid, "worker": pid} of the children alive now (either may be missing)."""
        found = {}
        for pid, command in children(self.served.process.pid).items():
            self.seen.add(pid)
            found["worker" if command.endswith(" worker") else "api"] = pid
        return found

    def both(self) -> dict[str, int]:
        return wait_for(lambda: len(roles := self.roles()) == 2 and roles, 60, "the API and a worker")

    def log(self) -> str:
        return self.log_path.read_text()


@pytest.fixture
def supervised(tmp_path):
    supervised = Supervised(tmp_path)
    try:
        supervised.both()
        yield supervised
    finally:
        supervised.served.client.close()
        supervised.served.process.terminate()
        supervised.served.process.wait(timeout=90)
        for pid in supervised.seen:  # only if the test failed: none should be left
            if not gone(pid) and " -m cli " in command_line(pid):
                os.kill(pid, signal.SIGKILL)


def test_a_killed_worker_is_restarted_and_runs_the_queued_fit(supervised, expert_payload):
    served, before = supervised.served, supervised.both()
    os.kill(before["worker"], signal.SIGKILL)
    fit_id = short_fit(served.client, served.headers, expert_payload)  # queued, with no worker
    after = wait_for(
        lambda: (roles := supervised.roles()).get("worker") not in (None, before["worker"]) and roles,
        30,
        "a new worker",
    )
    assert after["api"] == before["api"]
    wait_for(
        lambda: (
            served.client.get(f"/v1/fits/{fit_id}", headers=served.headers).json()["state"] == "succeeded"
        ),
        60,
        "the restarted worker to run the fit",
    )
    assert f"the worker (pid {before['worker']}) was killed by SIGKILL" in supervised.log()
    assert "restarting it in 1 s" in supervised.log()


def test_sigterm_to_serve_stops_the_api_and_the_worker_gracefully(supervised, expert_payload):
    served, pids = supervised.served, supervised.both()
    fit_id = long_robust_fit(served.client, served.headers, expert_payload)

    def iteration() -> int:
        return served.client.get(f"/v1/fits/{fit_id}", headers=served.headers).json()["progress"]["iteration"]

    wait_for(iteration, 60, "the worker to run the fit")
    served.process.send_signal(signal.SIGTERM)
    assert served.process.wait(timeout=60) == -signal.SIGTERM  # died by it, once its children had stopped
    assert gone(pids["api"]) and gone(pids["worker"])
    with Database(supervised.database_url).session() as session:  # SIGTERM, not SIGKILL: given back
        assert session.scalars(select(FitAttempt.outcome)).all() == ["released"]


def test_the_api_killed_stops_the_worker_and_serve(supervised):
    pids = supervised.both()
    os.kill(pids["api"], signal.SIGKILL)
    wait_for(lambda: gone(pids["worker"]), 30, "the worker to stop")
    assert supervised.served.process.wait(timeout=30) == 1
    assert f"the API (pid {pids['api']}) was killed by SIGKILL; stopping the worker" in supervised.log()


@pytest.mark.processes
@pytest.mark.parametrize("killed", ["api", "serve"])
def test_the_apis_own_processes_stop_with_it_and_free_the_port(tmp_path, killed):
    supervised = Supervised(tmp_path, "--processes", "2")
    port = supervised.served.client.base_url.port
    try:
        api = supervised.both()["api"]

        def apis_own() -> list[int]:  # its two processes (and multiprocessing's resource tracker)
            found = children(api)
            return list(found) if sum("spawn_main" in command for command in found.values()) == 2 else []

        uvicorns = wait_for(apis_own, 60, "the API's two processes")
        if killed == "api":
            os.kill(api, signal.SIGKILL)
            assert supervised.served.process.wait(timeout=60) == 1
        else:
            supervised.served.process.kill()
            supervised.served.process.wait(timeout=10)
        wait_for(lambda: all(gone(pid) for pid in [api, *uvicorns]), 30, "the API's processes to stop")
        with socket.socket() as listening:  # the port is free for the next serve
            listening.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listening.bind(("127.0.0.1", port))
    finally:
        supervised.served.client.close()
        for pid in children(supervised.served.process.pid):
            os.kill(pid, signal.SIGKILL)
        if supervised.served.process.poll() is None:
            supervised.served.process.kill()
            supervised.served.process.wait()


def test_serve_killed_takes_the_api_and_the_worker_with_it(supervised):
    pids = supervised.both()
    supervised.served.process.kill()  # nothing of serve runs: the kernel signals its children
    supervised.served.process.wait(timeout=10)
    wait_for(lambda: gone(pids["api"]) and gone(pids["worker"]), 30, "the API and the worker to stop")


@pytest.mark.processes
@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGKILL])
def test_an_api_stopped_or_killed_leaves_no_evaluation_process_behind(tmp_path, stop):
    served = start_serve(tmp_path)
    try:
        body = {
            "K": [[0.1, 0.2]],
            "A_bar": [[0.5, 0.0], [0.0, 0.5]],
            "B_bar": [[1.0], [0.0]],
            "D": [[50.0, 0, 0], [0, 50.0, 0], [0, 0, 50.0]],
        }
        assert served.client.post("/v1/evaluations", json=body, headers=served.headers).status_code == 200
        pool = [pid for pid, command in children(served.process.pid).items() if "spawn_main" in command]
        assert len(pool) == 1, children(served.process.pid)
        os.kill(served.process.pid, stop)
        served.process.wait(timeout=40)
        wait_for(lambda: gone(pool[0]), 10, "the evaluation process to end with the API")
    finally:
        served.process.kill()
        served.process.wait()


HEADER_TIMEOUT_SECONDS = 6
SLOW_CLIENTS = 50
ROOM = 5  # connections the cap leaves beside the slow clients


@pytest.mark.processes
def test_connections_that_never_finish_their_request_head_are_closed_and_capped(tmp_path):
    log_path = tmp_path / "serve.log"
    with open(log_path, "w") as log:
        served = start_serve(
            tmp_path,
            log=log,
            RLQR_HTTP_HEADER_TIMEOUT_SECONDS=str(HEADER_TIMEOUT_SECONDS),
            RLQR_HTTP_MAX_CONNECTIONS=str(SLOW_CLIENTS + ROOM),
        )
    address = ("127.0.0.1", served.client.base_url.port)
    opened = []
    try:
        slow = [socket.create_connection(address) for _ in range(SLOW_CLIENTS)]
        opened += slow
        for connection in slow:
            connection.sendall(b"GET /v1/fits HTTP/1.1\r\nHost: x\r\n")  # and never the empty line
        # A fresh connection (closed after it) answers while they hang.
        assert (
            served.client.get("/v1/fits", headers=served.headers | {"Connection": "close"}).status_code == 200
        )
        time.sleep(0.5)  # the server has seen that connection close
        extra = [socket.create_connection(address) for _ in range(2 * ROOM)]
        opened += extra
        time.sleep(1.0)  # the server has accepted them, and closed those past the cap
        assert [_closed_by_server(c) for c in extra] == [False] * ROOM + [True] * ROOM
        assert not any(_closed_by_server(c) for c in slow)  # not before their time
        for connection in [*slow, *extra[:ROOM]]:  # then every one, those that sent nothing included
            connection.setblocking(True)
            connection.settimeout(HEADER_TIMEOUT_SECONDS + 30)
            assert connection.recv(1) == b""
        assert served.client.get("/v1/fits", headers=served.headers).status_code == 200
    finally:
        for connection in opened:
            connection.close()
        served.client.close()
        served.process.terminate()
        served.process.wait(timeout=60)
    log_text = log_path.read_text()
    assert "closed 1 new connection(s) at once" in log_text
    assert "closed 1 connection(s) whose request head was not whole" in log_text


@pytest.mark.processes
def test_a_request_head_past_the_cap_is_refused_whether_it_comes_at_once_or_in_pieces(tmp_path):
    served = start_serve(tmp_path, RLQR_HTTP_MAX_HEADER_BYTES="16384")
    address = ("127.0.0.1", served.client.base_url.port)
    try:
        for padding, pieces in ((100_000, 1), (100_000, 50), (1_000_000, 1), (15_000, 1)):
            head = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Padding: " + b"a" * padding + b"\r\n\r\n"
            with socket.create_connection(address, timeout=30) as connection:
                size = -(-len(head) // pieces)
                for start in range(0, len(head), size):
                    with contextlib.suppress(OSError):  # the server may have closed it already
                        connection.sendall(head[start : start + size])
                answer = b""
                with contextlib.suppress(OSError):
                    while chunk := connection.recv(65536):
                        answer += chunk
                        if b"\r\n\r\n" in answer and padding < 16384:
                            break
            status = answer.split(b"\r\n", 1)[0]
            if padding < 16384:
                assert status == b"HTTP/1.1 200 OK", answer[:200]
            else:  # refused; a head sent on past the refusal may reset the connection before the answer
                assert status in (b"HTTP/1.1 431 Request Header Fields Too Large", b""), (padding, pieces)
                assert status or pieces == 1, (padding, pieces)  # a reset, never a 200
        assert served.client.get("/healthz").status_code == 200
    finally:
        served.client.close()
        served.process.terminate()
        served.process.wait(timeout=60)


def _closed_by_server(connection: socket.socket) -> bool:
    """Whether the server has closed it (end of stream), looking without waiting."""
    connection.setblocking(False)
    try:
        return connection.recv(1) == b""
    except BlockingIOError:
        return False


@pytest.mark.processes
def test_request_bodies_that_trickle_are_closed_and_others_answered(tmp_path):
    log_path = tmp_path / "serve.log"
    with open(log_path, "w") as log:
        served = start_serve(
            tmp_path,
            log=log,
            RLQR_HTTP_BODY_TIMEOUT_SECONDS="1",
            RLQR_HTTP_BODY_MIN_BYTES_PER_SECOND="1000",
            RLQR_HTTP_LIMIT_CONCURRENCY="20",
        )
    address = ("127.0.0.1", served.client.base_url.port)
    head = (
        f"POST /v1/datasets HTTP/1.1\r\nHost: x\r\nAuthorization: {served.headers['Authorization']}\r\n"
        "Content-Type: application/json\r\nContent-Length: 100000\r\n\r\n"
    ).encode()
    trickling = [socket.create_connection(address) for _ in range(30)]  # more than may be in flight
    try:
        for connection in trickling:
            connection.sendall(head + b"{")
        started = time.monotonic()
        while not all(_drained_to_the_end(c) for c in trickling):
            assert time.monotonic() - started < 15, "trickling bodies were not closed"
            for connection in trickling:
                with contextlib.suppress(OSError):
                    connection.sendall(b" ")  # a byte every 0.2 s: alive, far below the rate
            time.sleep(0.2)
        assert 1 <= time.monotonic() - started
        # A large body sent at once, and a small one, are answered as ever.
        big = {
            "name": "big",
            "trajectories": [{"states": [[0.1, 0.2]] * 2001, "actions": [[0.3]] * 2000}] * 20,
        }
        assert served.client.post("/v1/datasets", json=big, headers=served.headers).status_code == 201
        assert served.client.get("/v1/fits", headers=served.headers).status_code == 200
    finally:
        for connection in trickling:
            connection.close()
        served.stop()
    assert "whose request body came slower than RLQR_HTTP_BODY_MIN_BYTES_PER_SECOND" in log_path.read_text()


def _drained_to_the_end(connection: socket.socket) -> bool:
    """Whether the server has closed it, reading all it sent (a 503's response first) without
    waiting."""
    connection.setblocking(False)
    try:
        while chunk := connection.recv(65536):
            del chunk
        return True
    except BlockingIOError:
        return False
    except OSError:  # reset
        return True


@pytest.mark.processes
def test_sigterm_ends_open_event_streams_with_an_event_and_stops_at_once(tmp_path, expert_payload):
    log_path = tmp_path / "serve.log"
    with open(log_path, "w") as log:
        served = start_serve(tmp_path, log=log)
    fit_id = short_fit(served.client, served.headers, expert_payload)  # queued: no worker runs it

    async def follow_until_closed(opened: asyncio.Event, count: int) -> list[str]:
        async with httpx.AsyncClient(base_url=served.url, headers=served.headers, timeout=60) as http:

            async def one() -> str:
                async with http.stream("GET", f"/v1/fits/{fit_id}/events") as response:
                    assert response.status_code == 200
                    text = ""
                    async for chunk in response.aiter_text():
                        text += chunk
                        if text.startswith("retry:"):
                            opened_count.append(1)
                            if len(opened_count) == count:
                                opened.set()
                    return text

            opened_count: list[int] = []
            return await asyncio.gather(*(one() for _ in range(count)))

    async def sigterm_once_open() -> tuple[list[str], float]:
        opened = asyncio.Event()
        streams = asyncio.create_task(follow_until_closed(opened, 5))
        await asyncio.wait_for(opened.wait(), 30)
        served.process.send_signal(signal.SIGTERM)
        sent = time.monotonic()
        texts = await streams
        await asyncio.to_thread(served.process.wait, 60)
        return texts, time.monotonic() - sent

    try:
        texts, took = asyncio.run(sigterm_once_open())
    finally:
        served.client.close()
        if served.process.poll() is None:
            served.process.kill()
            served.process.wait()
    assert served.process.returncode == -signal.SIGTERM  # died by it once done, as uvicorn does
    assert took < 10  # not the 30 s of the graceful time
    for text in texts:
        assert text.rstrip().endswith(
            'event: closing\ndata: {"reason": "the server is shutting down: connect again to follow the fit"}'
        ), text
    assert "Traceback" not in log_path.read_text()
