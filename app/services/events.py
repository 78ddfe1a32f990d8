"""A fit's progress as server-sent events, for the API's stream and the dashboard's."""

import asyncio
import json
import threading
from collections import Counter
from collections.abc import AsyncIterator, Callable
from typing import Any

import anyio.to_thread
from sqlalchemy.orm import Session

from app.db import Database
from app.models import TERMINAL_STATES, FitState
from app.services import fits
from app.services.errors import TooManyError

POLL_SECONDS = 0.5
REVOKED = {"error": "the API key was revoked"}
CLOSING = {"reason": "the server is shutting down: connect again to follow the fit"}
RETRY_AFTER_SECONDS = 5
RECONNECT_MILLISECONDS = 2000  # after a stream ends, when a browser's EventSource connects again


class OpenStreams:
    """The event streams each tenant has open in this API process, at most `most` each: every
    open stream polls the database twice a second, and 963 of one tenant's took another
    tenant's `GET /v1/fits` from 25 ms to 1.7 s. A stream counts from its first event to its
    end, however it ends (`held`); one refused (`refuse_past_the_most`) never started."""

    def __init__(self, most: int) -> None:
        self.most = most
        self.open: Counter[str] = Counter()

    def refuse_past_the_most(self, tenant_id: str) -> None:
        if self.open[tenant_id] >= self.most:
            raise TooManyError(
                f"this tenant has {self.open[tenant_id]} event streams open here, the most it may;"
                " close one first",
                RETRY_AFTER_SECONDS,
            )

    async def held(self, tenant_id: str, stream: AsyncIterator[str]) -> AsyncIterator[str]:
        self.open[tenant_id] += 1
        try:
            async for event in stream:
                yield event
        finally:
            self.open[tenant_id] -= 1


async def fit_events(
    database: Database, fit_id: str, authorised: Callable[[Session], bool], closing: threading.Event
) -> AsyncIterator[str]:
    """`progress` events (state, iteration and the new losses) as the fit runs, then one `end`
    event with the final state; or, once `authorised(session)` is False (its key was revoked),
    one `revoked` event and nothing more of the fit; or, once `closing` is set (the server is
    shutting down), one `closing` event, so that the client connects again (a browser's
    EventSource does so by itself, after the `retry` it was given). Polled every POLL_SECONDS."""

    def poll(seen: int) -> tuple[dict, list[dict]] | None:
        """`fits.progress_since`, or None once the caller is no longer authorised: one session
        and one trip to the thread pool for both."""
        with database.session() as session:
            if not authorised(session):
                return None
            return fits.progress_since(session, fit_id, seen)

    seen = 0
    yield f"retry: {RECONNECT_MILLISECONDS}\n\n"
    while True:
        if closing.is_set():
            yield _event("closing", CLOSING)
            return
        # Waiting between polls happens on the event loop, not in one of the thread pool's
        # threads (which every request shares).
        polled = await anyio.to_thread.run_sync(poll, seen)
        if polled is None:
            yield _event("revoked", REVOKED)
            return
        fit, losses = polled
        if fit["state"] == "deleted":
            yield _event("end", {"state": "deleted"})
            return
        seen = losses[-1]["iteration"] if losses else seen
        if losses or fit["state"] != FitState.QUEUED:
            progress = {name: fit[name] for name in ("state", "iteration", "total", "phase")}
            yield _event("progress", progress | {"losses": losses})
        if fit["state"] in TERMINAL_STATES:
            yield _event("end", {"state": fit["state"], "error": fit["error"]})
            return
        await asyncio.sleep(POLL_SECONDS)


def _event(name: str, data: dict[str, Any]) -> str:
    return f"event: {name}\ndata: {json.dumps(data)}\n\n"
