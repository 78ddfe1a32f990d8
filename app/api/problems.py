"""Errors as RFC 9457 problem details (application/problem+json), naming the field at fault."""

import logging
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from psycopg.errors import QueryCanceled
from pydantic import BaseModel, Field
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.db import DatabaseBusyError
from app.services.errors import (
    BusyError,
    ConflictError,
    InvalidError,
    NotFoundError,
    QueueFullError,
    RetryLaterError,
    ServiceError,
    TooManyError,
)
from robustlqr.errors import RobustLQRError

PROBLEM_JSON = "application/problem+json"
RETRY_AFTER_SECONDS = 1
log = logging.getLogger("rlqr.api")


class FieldError(BaseModel):
    field: str = Field(description="the field at fault, as the request names it: trajectories[0].states")
    message: str = Field(description="what is wrong with it")


class ProblemDetail(BaseModel):
    """The body of every error response (RFC 9457)."""

    type: str = Field(description="about:blank: the status says what kind of error it is")
    title: str = Field(description="the status's short name, or the kind of refusal")
    status: int = Field(description="the HTTP status")
    detail: str = Field(description="what happened")
    instance: str = Field(description="the request's path")
    errors: list[FieldError] | None = Field(
        default=None, description="the fields at fault; left out when the error is about no field"
    )


# Each error status and what it means; the OpenAPI document lists, per operation, those it can
# answer (app/api/openapi.py).
PROBLEM_STATUSES = {
    400: "The body could not be parsed",
    401: "No key, or a key that is not valid",
    404: "No such object for this tenant",
    405: "The path has no such method; Allow lists those it has",
    409: "The object is not in a state that allows this",
    413: "The body is larger than the limit",
    415: "The body is not application/json",
    422: "The request is not valid (a body field, a path or query value, an unknown or repeated query"
    " parameter); `errors` names the fields",
    429: "Too many requests for this tenant; see Retry-After",
    503: "The database is busy or unavailable; see Retry-After",
}


SERVICE_ERROR_STATUSES = {
    InvalidError: 422,
    NotFoundError: 404,
    ConflictError: 409,
    QueueFullError: 429,
    TooManyError: 429,
    BusyError: 503,
}


class Problem(Exception):  # noqa: N818 (RFC 9457 calls it a problem)
    """An error response: status, a short title, what happened, and the fields at fault."""

    def __init__(
        self,
        status: int,
        title: str,
        detail: str,
        field: str | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status, self.title, self.detail = status, title, detail
        self.errors: list[dict[str, str]] = [{"field": field, "message": detail}] if field is not None else []
        self.headers: Mapping[str, str] = headers or {}


def problem_response(
    status: int,
    title: str,
    detail: str,
    errors: Sequence[Mapping[str, str]] = (),
    instance: str = "",
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    body = {"type": "about:blank", "title": title, "status": status, "detail": detail, "instance": instance}
    if errors:
        body["errors"] = list(errors)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def _field(error: Mapping[str, Any]) -> str:
    """pydantic's error location as the service names fields: trajectories[0].states[1][2]."""
    if error["type"] == "json_invalid":
        return "body"
    location = list(error["loc"])
    if location and location[0] in ("body", "query", "path", "header", "cookie"):
        location = location[1:]
    field = ""
    for part in location:
        field += f"[{part}]" if isinstance(part, int) else (f".{part}" if field else str(part))
    return field or "body"


def install(app: FastAPI) -> None:
    @app.exception_handler(Problem)
    async def _problem(request: Request, error: Problem) -> JSONResponse:
        return problem_response(
            error.status, error.title, error.detail, error.errors, request.url.path, error.headers
        )

    @app.exception_handler(ServiceError)
    async def _refused(request: Request, error: ServiceError) -> JSONResponse:
        errors = [{"field": error.field, "message": error.detail}] if error.field is not None else []
        headers = None
        if isinstance(error, RetryLaterError):
            headers = {"Retry-After": str(error.retry_after_seconds)}
        status = SERVICE_ERROR_STATUSES[type(error)]
        return problem_response(status, error.title, error.detail, errors, request.url.path, headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, error: RequestValidationError) -> JSONResponse:
        media_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if any(e["loc"] == ("body",) for e in error.errors()) and not media_type.endswith("json"):
            detail = f"the body must be application/json, not {media_type or 'unlabelled'}"
            errors = [{"field": "Content-Type", "message": detail}]
            return problem_response(415, "Unsupported media type", detail, errors, request.url.path)
        errors = [{"field": _field(e), "message": e["msg"]} for e in error.errors()]
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return problem_response(422, "Invalid request", detail, errors, request.url.path)

    @app.exception_handler(RobustLQRError)
    async def _numerics(request: Request, error: RobustLQRError) -> JSONResponse:
        return problem_response(422, "Invalid numbers", str(error), (), request.url.path)

    @app.exception_handler(OperationalError)
    @app.exception_handler(DatabaseBusyError)
    async def _database_unavailable(
        request: Request, error: OperationalError | DatabaseBusyError
    ) -> JSONResponse:
        # SQLite's lock held past the busy timeout, or PostgreSQL unreachable: nothing was written
        # (the session rolls back), so the client may simply retry.
        log.warning("database unavailable: %s", getattr(error, "orig", error))
        detail = "the database is busy or unavailable; retry after the time in Retry-After"
        if isinstance(getattr(error, "orig", None), QueryCanceled):  # past the statement timeout
            detail = (
                "the query took longer than the database allows; ask for less (fewer filters, a smaller page)"
            )
        headers = {"Retry-After": str(RETRY_AFTER_SECONDS)}
        return problem_response(503, "Service unavailable", detail, (), request.url.path, headers)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, error: StarletteHTTPException) -> JSONResponse:
        headers = getattr(error, "headers", None)
        errors: list[dict[str, str]] = []
        if error.status_code == 400:  # the body could not be parsed at all
            errors = [{"field": "body", "message": str(error.detail)}]
        if error.status_code == 405:
            headers = {"Allow": ", ".join(allowed_methods(request))}
        return problem_response(
            error.status_code, str(error.detail), str(error.detail), errors, request.url.path, headers
        )


def allowed_methods(request: Request) -> list[str]:
    """The methods of the path the request names, as the OpenAPI document lists them: those of
    the endpoints with the most specific template that matches it (a literal segment before a
    parameter: `/v1/datasets/upload`, not `/v1/datasets/{dataset_id}`)."""
    path = request.scope["path"]
    matching = [route for route in request.app.state.endpoints if route.path_regex.match(path)]
    if not matching:
        return []
    template = min(matching, key=lambda route: route.path.count("{")).path
    return sorted(set().union(*(route.methods or set() for route in matching if route.path == template)))
