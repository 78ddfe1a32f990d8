"""Limits on what clients may ask of the service: body size (413, checked before the body is
parsed), body encodings (415, 501), requests per second and fits waiting in the queue, per
tenant (429 with Retry-After)."""

import json
import math
import time

import limits
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.api.problems import PROBLEM_JSON, Problem
from app.models import Tenant


async def send_problem(send: Send, scope: Scope, status: int, title: str, detail: str, field: str) -> None:
    """An RFC 9457 answer from a middleware, before the app (and its exception handlers) run."""
    body = json.dumps(
        {
            "type": "about:blank",
            "title": title,
            "status": status,
            "detail": detail,
            "instance": scope["path"],
            "errors": [{"field": field, "message": detail}],
        }
    ).encode()
    headers = [(b"content-type", PROBLEM_JSON.encode()), (b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class PlainBodies:
    """Pure ASGI middleware: a request body must come as the bytes it means. Nothing here decodes
    a content coding (gzip, br: send .npz for compressed data) or a transfer coding other than
    chunked, so a body in one would be parsed as what it is not, or its header silently
    ignored: refused instead, 415 for a Content-Encoding (RFC 9110, 15.5.16), 501 for a
    Transfer-Encoding (RFC 9112, 6.1), 400 for both Transfer-Encoding and Content-Length
    (RFC 9112, 6.3)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            headers = scope["headers"]
            content = _codings(headers, b"content-encoding") - {"identity"}
            transfer = _codings(headers, b"transfer-encoding") - {"chunked"}
            if content:
                detail = (
                    f"Content-Encoding {', '.join(sorted(content))} is not accepted: send the body as it is"
                )
                return await send_problem(
                    send, scope, 415, "Unsupported media type", detail, "Content-Encoding"
                )
            if transfer:
                detail = (
                    f"Transfer-Encoding {', '.join(sorted(transfer))} is not implemented: only chunked is"
                )
                return await send_problem(send, scope, 501, "Not implemented", detail, "Transfer-Encoding")
            if _codings(headers, b"transfer-encoding") and any(
                key == b"content-length" for key, _ in headers
            ):
                # Which of the two ends the body is how requests are smuggled past a proxy.
                detail = "a request has Transfer-Encoding or Content-Length, not both"
                return await send_problem(send, scope, 400, "Bad request", detail, "Transfer-Encoding")
        await self.app(scope, receive, send)


def _codings(headers: list[tuple[bytes, bytes]], name: bytes) -> set[str]:
    """The codings a (possibly repeated, comma-separated) header names, lower case."""
    values = (value.decode("latin-1") for key, value in headers if key == name)
    return {coding.strip().lower() for value in values for coding in value.split(",") if coding.strip()}


class BodySizeLimit:
    """Pure ASGI middleware: refuses bodies over `max_bytes`, by Content-Length or, for
    chunked uploads, by counting as the body arrives. A chunked body found too large is read
    on to its end (discarded, up to `max_bytes` more) before the 413 goes out: a server that
    closes on a client still sending resets the connection, and the client loses the answer."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            return await self._refuse(scope, send)
        received = 0
        refused = False

        async def counting_receive() -> Message:
            nonlocal received, refused
            message = await receive()
            if message["type"] == "http.request" and not refused:
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    refused = True
                    await self._drain(receive, message)
                    await self._refuse(scope, send)
                    return {"type": "http.disconnect"}  # the app stops reading; what it sends is dropped
            return message

        async def send_unless_refused(message: Message) -> None:
            if not refused:
                await send(message)

        await self.app(scope, counting_receive, send_unless_refused)

    async def _drain(self, receive: Receive, message: Message) -> None:
        discarded = 0
        while message.get("more_body", False) and discarded <= self.max_bytes:
            message = await receive()
            discarded += len(message.get("body", b""))

    async def _refuse(self, scope: Scope, send: Send) -> None:
        detail = f"the request body is larger than {self.max_bytes} bytes"
        await send_problem(send, scope, 413, "Payload too large", detail, "body")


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
