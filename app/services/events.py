"""A fit's progress as server-sent events, for the API's stream and the dashboard's."""

import asyncio
import json
from collections.abc import AsyncIterator, Callable
from typing import Any

import anyio.to_thread
from sqlalchemy.orm import Session

from app.db import Database
from app.models import TERMINAL_STATES, FitState
from app.services import fits

POLL_SECONDS = 0.5
REVOKED = {"error": "the API key was revoked"}


async def fit_events(
    database: Database, fit_id: str, authorised: Callable[[Session], bool]
) -> AsyncIterator[str]:
    """`progress` events (state, iteration and the new losses) as the fit runs, then one `end`
    event with the final state; or, once `authorised(session)` is False (its key was revoked),
    one `revoked` event and nothing more of the fit. Polled every POLL_SECONDS."""

    def poll(seen: int) -> tuple[dict, list[dict]] | None:
        """`fits.progress_since`, or None once the caller is no longer authorised: one session
        and one trip to the thread pool for both."""
        with database.session() as session:
            if not authorised(session):
                return None
            return fits.progress_since(session, fit_id, seen)

    seen = 0
    while True:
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
            progress = {name: fit[name] for name in ("state", "iteration", "total")}
            yield _event("progress", progress | {"losses": losses})
        if fit["state"] in TERMINAL_STATES:
            yield _event("end", {"state": fit["state"], "error": fit["error"]})
            return
        await asyncio.sleep(POLL_SECONDS)


def _event(name: str, data: dict[str, Any]) -> str:
    return f"event: {name}\ndata: {json.dumps(data)}\n\n"
