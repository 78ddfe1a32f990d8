"""Each request gets an id (the client's X-Request-ID if it is a sane one, else a new one),
returned in X-Request-ID, attached to every log line written while the request runs, and one
access line at its end: method, path (never the query or the headers), status and duration."""

import logging
import re
import time
import uuid

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.core.json_logs import request_id

HEADER = b"x-request-id"
SANE_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")
log = logging.getLogger("rlqr.access")


class RequestLog:
    """Pure ASGI middleware."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        given = dict(scope["headers"]).get(HEADER, b"").decode("latin-1")
        current = given if SANE_ID.fullmatch(given) else uuid.uuid4().hex
        token = request_id.set(current)
        status, start = [500], time.perf_counter()

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
                message["headers"] = [*message.get("headers", []), (HEADER, current.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            fields = {
                "method": scope["method"],
                "path": scope["path"],
                "status": status[0],
                "duration_ms": round(1000 * (time.perf_counter() - start), 2),
            }
            log.info("%s %s %s", scope["method"], scope["path"], status[0], extra=fields)
            request_id.reset(token)
