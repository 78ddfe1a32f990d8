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
- a new connection past `http_max_connections` open ones is closed at once, before it costs
  anything but its descriptor, and the cap is kept below the open-file limit.

h11 rather than httptools (uvicorn's choice when both are installed): h11 refuses a request
head over `h11_max_incomplete_event_size` (`http_max_header_bytes`), while httptools accepts
headers without end (50 MB of them were accepted here) and keeps them all in memory. The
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
    return ConnectionLimits(settings.http_header_timeout_seconds, cap)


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

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self.limits.max_connections:
            REFUSED.add()
            transport.close()
            return
        self._watch_request_head()

    def handle_events(self) -> None:
        super().handle_events()
        self._watch_request_head()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._watch_request_head()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_deadline()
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
