"""Errors as RFC 9457 problem details (application/problem+json), naming the field at fault."""

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from robustlqr.errors import RobustLQRError

PROBLEM_JSON = "application/problem+json"


class Problem(Exception):  # noqa: N818 (RFC 9457 calls it a problem)
    """An error response: status, a short title, what happened, and the fields at fault."""

    def __init__(self, status: int, title: str, detail: str, field: str | None = None, headers=None):
        super().__init__(detail)
        self.status, self.title, self.detail = status, title, detail
        self.errors = [{"field": field, "message": detail}] if field else []
        self.headers = headers or {}


def problem_response(status: int, title: str, detail: str, errors=(), instance: str = "", headers=None):
    body = {"type": "about:blank", "title": title, "status": status, "detail": detail, "instance": instance}
    if errors:
        body["errors"] = list(errors)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def _field(location) -> str:
    parts = [str(part) for part in location if part not in ("body", "query", "path", "header")]
    return ".".join(parts) or ".".join(str(part) for part in location)


def install(app: FastAPI) -> None:
    @app.exception_handler(Problem)
    async def _problem(request: Request, error: Problem):
        return problem_response(
            error.status, error.title, error.detail, error.errors, request.url.path, error.headers
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, error: RequestValidationError):
        errors = [{"field": _field(e["loc"]), "message": e["msg"]} for e in error.errors()]
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return problem_response(422, "Invalid request", detail, errors, request.url.path)

    @app.exception_handler(RobustLQRError)
    async def _numerics(request: Request, error: RobustLQRError):
        return problem_response(422, "Invalid numbers", str(error), (), request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, error: StarletteHTTPException):
        return problem_response(
            error.status_code,
            str(error.detail),
            str(error.detail),
            (),
            request.url.path,
            getattr(error, "headers", None),
        )
