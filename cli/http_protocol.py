"""The HTTP protocol `rlqr serve` runs: uvicorn's h11 one with a header timeout and a cap on
open connections.

uvicorn (0.57) arms no timer on a connection until its first response has gone out (the
keep-alive timer, in `on_response_complete`), and every byte received cancels that one
(`data_received`). A client that sends part of a request head and then nothing holds its
connection, a file descriptor, for good: some 20,000 of them exhausted the process's open-file
limit and the API stopped accepting anyone. `limit_concurrency` does not help, it answers 503
only once a request head is whole. So:

- a connection waiting for a request head (the first, or the next one on a kept-alive
  connection) is closed if the head is not whole within `http_header_timeout_seconds`;
- a request body must keep coming: it may take `http_body_timeout_seconds`, and then as long as
  it has averaged `http_body_min_bytes_per_second` (each byte buys 1 / rate more seconds, as
  Apache's mod_reqtimeout does); a body sent a byte every 5 s held its connection and a
  request's place for good, and 39 of them made every other client get 503 for 30 s. Time
  while the app is not reading (uvicorn's flow control paused the socket) does not count;
- a new connection past `http_max_connections` open ones is closed at once, before it costs
  anything but its descriptor, and the cap is kept below the open-file limit.

h11 rather than httptools (uvicorn's choice when both are installed): h11 refuses a request
head over `h11_max_incomplete_event_size` (`http_max_header_bytes`) while it is incomplete,
while httptools accepts headers without end (50 MB of them were accepted here) and keeps them
all in memory. h11 parses a head that arrives whole in one read whatever its size (100 KB of
headers sent at once were answered 200), so the head's size is also counted here as it comes:
past `http_max_header_bytes`, 431 and the connection closed. The
idle time between two requests is bounded by the smaller of the keep-alive and header
timeouts, as both run then."""

import asyncio
import functools
import logging
import math
import resource
import time
from dataclasses import dataclass
from typing import Any

import h11
from uvicorn.config import Config
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.server import ServerState

from app.core.config import get_settings

log = logging.getLogger("rlqr.http")
# Descriptors an API process needs besides its connections: the database pool's (on SQLite
# each connection holds the file, its journal and its shared memory), the listening socket,
# the logs, the pipes of uvicorn's processes.
RESERVED_DESCRIPTORS = 256
TALLY_INTERVAL_SECONDS = 10.0


@dataclass(frozen=True)
class ConnectionLimits:
    header_timeout_seconds: float
    max_connections: int
    body_timeout_seconds: float
    body_min_bytes_per_second: float
    max_header_bytes: int


@functools.cache
def connection_limits() -> ConnectionLimits:
    """The settings' limits, the cap lowered (with a warning) to fit the open-file limit."""
    settings = get_settings()
    cap = settings.http_max_connections
    soft_limit, _hard_limit = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft_limit != resource.RLIM_INFINITY and cap > soft_limit - RESERVED_DESCRIPTORS:
        cap = max(1, soft_limit - RESERVED_DESCRIPTORS)
        log.warning(
            "RLQR_HTTP_MAX_CONNECTIONS=%d lowered to %d: the open-file limit is %d (ulimit -n)",
            settings.http_max_connections,
            cap,
            soft_limit,
        )
    return ConnectionLimits(
        settings.http_header_timeout_seconds,
        cap,
        settings.http_body_timeout_seconds,
        settings.http_body_min_bytes_per_second,
        settings.http_max_header_bytes,
    )


class Tally:
    """A warning that may come thousands of times a second under attack: logged at most once
    every TALLY_INTERVAL_SECONDS, with how many times it happened since the last line."""

    def __init__(self, message: str) -> None:
        self.message, self.count, self.logged_at = message, 0, -math.inf

    def add(self) -> None:
        self.count += 1
        if time.monotonic() - self.logged_at >= TALLY_INTERVAL_SECONDS:
            log.warning(self.message, self.count)
            self.count, self.logged_at = 0, time.monotonic()


REFUSED = Tally("closed %d new connection(s) at once: RLQR_HTTP_MAX_CONNECTIONS were open")
TIMED_OUT = Tally(
    "closed %d connection(s) whose request head was not whole in RLQR_HTTP_HEADER_TIMEOUT_SECONDS"
)
HEAD_TOO_LARGE = Tally("refused %d request(s) whose head was larger than RLQR_HTTP_MAX_HEADER_BYTES")
_HEAD_TOO_LARGE_BODY = (
    b'{"type":"about:blank","title":"Request Header Fields Too Large","status":431,'
    b'"detail":"the request head is larger than the server accepts (RLQR_HTTP_MAX_HEADER_BYTES)"}'
)
_HEAD_TOO_LARGE_RESPONSE = (
    b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-type: application/problem+json\r\n"
    + f"content-length: {len(_HEAD_TOO_LARGE_BODY)}\r\nconnection: close\r\n\r\n".encode()
    + _HEAD_TOO_LARGE_BODY
)
TOO_SLOW = Tally(
    "closed %d connection(s) whose request body came slower than RLQR_HTTP_BODY_MIN_BYTES_PER_SECOND"
)


class GuardedH11Protocol(H11Protocol):
    def __init__(
        self,
        config: Config,
        server_state: ServerState,
        app_state: dict[str, Any],
        _loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        super().__init__(config, server_state, app_state, _loop)
        self.limits = connection_limits()
        self.head_deadline: asyncio.TimerHandle | None = None
        self.body_check: asyncio.TimerHandle | None = None
        self.body_since = 0.0  # when the body's allowance started
        self.body_bytes = 0  # received since then
        self.head_bytes = 0  # of the request head being received

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self.limits.max_connections:
            REFUSED.add()
            transport.close()
            return
        self._watch_request_head()

    def data_received(self, data: bytes) -> None:
        if self.body_check is not None:
            self.body_bytes += len(data)
        if self.conn.their_state is h11.IDLE and self._head_too_large(data):
            HEAD_TOO_LARGE.add()
            self.transport.write(_HEAD_TOO_LARGE_RESPONSE)
            self.transport.close()
            return
        super().data_received(data)

    def _head_too_large(self, data: bytes) -> bool:
        """Whether the request head being received, with `data`, passes the cap (to its blank
        line, where `data` holds it; else all of it so far)."""
        before, self.head_bytes = self.head_bytes, self.head_bytes + len(data)
        end = data.find(b"\r\n\r\n")
        size = before + end + 4 if end >= 0 else self.head_bytes
        return size > self.limits.max_header_bytes

    def handle_events(self) -> None:
        super().handle_events()
        if self.conn.their_state is not h11.IDLE:  # the head is whole: the next one counts anew
            self.head_bytes = 0
        self._watch_request_head()
        self._watch_request_body()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._watch_request_head()
        self._watch_request_body()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_deadline()
        self._cancel_body_check()
        super().connection_lost(exc)

    def _watch_request_head(self) -> None:
        """A deadline runs while, and only while, the connection waits for a request head
        (h11's IDLE: nothing or only part of the head received since the last request)."""
        waiting = self.conn.their_state is h11.IDLE and not self.transport.is_closing()
        if not waiting:
            self._cancel_head_deadline()
        elif self.head_deadline is None:
            self.head_deadline = self.loop.call_later(
                self.limits.header_timeout_seconds, self._head_timed_out
            )

    def _cancel_head_deadline(self) -> None:
        if self.head_deadline is not None:
            self.head_deadline.cancel()
            self.head_deadline = None

    def _head_timed_out(self) -> None:
        self.head_deadline = None
        TIMED_OUT.add()
        self.transport.close()

    def _watch_request_body(self) -> None:
        """A check runs while, and only while, the connection receives a request body (h11's
        SEND_BODY: the head whole, the body not yet)."""
        receiving = self.conn.their_state is h11.SEND_BODY and not self.transport.is_closing()
        if not receiving:
            self._cancel_body_check()
        elif self.body_check is None:
            self.body_since, self.body_bytes = time.monotonic(), 0
            self.body_check = self.loop.call_later(self.limits.body_timeout_seconds, self._check_body)

    def _check_body(self) -> None:
        now = time.monotonic()
        if self.flow.read_paused:  # the app is not reading: the client is not the slow one
            self.body_since, self.body_bytes = now, 0
            self.body_check = self.loop.call_later(self.limits.body_timeout_seconds, self._check_body)
            return
        allowed_until = (
            self.body_since
            + self.limits.body_timeout_seconds
            + self.body_bytes / self.limits.body_min_bytes_per_second
        )
        if now < allowed_until:
            self.body_check = self.loop.call_later(allowed_until - now, self._check_body)
            return
        self.body_check = None
        TOO_SLOW.add()
        self.transport.close()

    def _cancel_body_check(self) -> None:
        if self.body_check is not None:
            self.body_check.cancel()
            self.body_check = None
