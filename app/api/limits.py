"""Limits on what clients may ask of the service: body size (413, checked before the body is
parsed), requests per second and fits waiting in the queue, per tenant (429 with Retry-After)."""

import json
import math
import time

import limits
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.problems import PROBLEM_JSON, Problem
from app.models import Tenant


class BodySizeLimit:
    """Pure ASGI middleware: refuses bodies over `max_bytes`, by Content-Length or, for
    chunked uploads, by counting as the body arrives."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            return await self._refuse(scope, send)
        received = 0

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyTooLargeError
            return message

        try:
            await self.app(scope, counting_receive, send)
        except _BodyTooLargeError:
            await self._refuse(scope, send)

    async def _refuse(self, scope: Scope, send: Send) -> None:
        detail = f"the request body is larger than {self.max_bytes} bytes"
        body = json.dumps(
            {
                "type": "about:blank",
                "title": "Payload too large",
                "status": 413,
                "detail": detail,
                "instance": scope["path"],
                "errors": [{"field": "body", "message": detail}],
            }
        ).encode()
        headers = [(b"content-type", PROBLEM_JSON.encode()), (b"content-length", str(len(body)).encode())]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": body})


class _BodyTooLargeError(Exception):
    pass


class RequestRate:
    """Requests per tenant in a moving window, counted in this API process (each process of a
    scaled-out API counts its own share)."""

    def __init__(self, rate: str) -> None:
        self.rate = limits.parse(rate)
        self.limiter = limits.strategies.MovingWindowRateLimiter(limits.storage.MemoryStorage())

    def check(self, tenant: Tenant) -> None:
        if self.limiter.hit(self.rate, tenant.id):
            return
        reset = self.limiter.get_window_stats(self.rate, tenant.id).reset_time
        wait = max(1, math.ceil(reset - time.time()))
        raise Problem(
            429,
            "Too many requests",
            f"more than {self.rate} for this tenant",
            headers={"Retry-After": str(wait)},
        )
