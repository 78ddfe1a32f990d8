"""What the dashboard answers with: pages rendered from its templates, each with the security
headers and the CSRF cookie; a refusal as a page; the redirect back to sign in; images; the
pager of a listing page. Its cookies are named and set here."""

import hashlib
import hmac
import secrets
from datetime import timedelta
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import urlencode

from fastapi import Request, Response
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.templating import Jinja2Templates
from sqlalchemy import Select
from sqlalchemy.orm import Session

from app.api import pagination
from app.api.problems import SERVICE_ERROR_STATUSES, Problem
from app.core.config import Settings
from app.dashboard import formatting
from app.models import Tenant
from app.services.errors import ServiceError

Row = TypeVar("Row")
templates = Jinja2Templates(directory=Path(__file__).parent / "templates")
formatting.install(templates.env)
SESSION_COOKIE = "rlqr_session"
# Cross-site request forgery: every form carries a token that another site can neither read nor
# make (`csrf_token`), and a POST whose form value is not it is refused. Before signing in, the
# token is this cookie's value.
CSRF_COOKIE = "rlqr_csrf"
SESSION_LIFETIME = timedelta(hours=12)
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; frame-ancestors 'none'; form-action 'self'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}
# What changes as a fit runs (its plots, its events) and the assets: fetched anew each time.
UNCACHED_HEADERS = SECURITY_HEADERS | {"Cache-Control": "no-cache"}
PAGE_SIZE = 25


def session_csrf_token(session_token: str) -> str:
    """The CSRF token of a signed-in session: derived from its token (an HttpOnly cookie), so
    bound to it. A double-submitted cookie alone was not: anyone who could set the browser's
    cookies (a sibling subdomain) could make a cookie and a form field that agree."""
    return hmac.new(session_token.encode(), b"rlqr dashboard form", hashlib.sha256).hexdigest()


def render(request: Request, template: str, status: int = 200, **context: Any) -> HTMLResponse:
    """The template as a page, with the CSRF token its forms carry: the session's
    (`session_csrf_token`), or before signing in the browser's CSRF cookie (a new one set)."""
    cookie = request.cookies.get(CSRF_COOKIE) or secrets.token_urlsafe(32)
    session = request.cookies.get(SESSION_COOKIE)
    csrf = session_csrf_token(session) if session else cookie
    response = templates.TemplateResponse(
        request, template, context | {"csrf": csrf}, status_code=status, headers=SECURITY_HEADERS
    )
    set_cookie(request, response, CSRF_COOKIE, cookie)
    return response


def refusal(request: Request, tenant: Tenant, error: ServiceError | Problem) -> HTMLResponse:
    """A refusal as a page: what was refused, in words, with the status the API would answer."""
    if isinstance(error, Problem):
        status, title = error.status, error.title
    else:
        status, title = SERVICE_ERROR_STATUSES.get(type(error), 422), error.title
    return render(request, "error.html", status, title=title.lower(), tenant=tenant, message=error.detail)


def redirect(path: str) -> RedirectResponse:
    """The browser sent on to `path` (303: it follows with a GET, as after every form)."""
    return RedirectResponse(path, status_code=303, headers=SECURITY_HEADERS)


def to_sign_in() -> RedirectResponse:
    return redirect("/")


def png(image: bytes) -> Response:
    return Response(image, media_type="image/png", headers=UNCACHED_HEADERS)


def set_cookie(request: Request, response: Response, name: str, value: str) -> None:
    lifetime = int(SESSION_LIFETIME.total_seconds())
    secure = request.url.scheme == "https"
    response.set_cookie(name, value, max_age=lifetime, httponly=True, samesite="strict", secure=secure)


def listed(
    session: Session,
    query: Select[Row],
    settings: Settings,
    path: str,
    parameters: dict[str, Any],
    page_token: str | None = None,
    page_size: int | None = None,
) -> tuple[list[Row], dict[str, Any]]:
    """One page of the query, and what the template's pager needs: the links to the first and
    the next page (with the same `parameters`) and the page's first and last positions."""
    items, next_token = pagination.fetch(session, query, page_size or PAGE_SIZE, page_token, settings)
    offset = pagination.decode(page_token)
    kept = parameters | {"page_size": page_size}
    return items, {
        "first": offset + 1,
        "last": offset + len(items),
        "paged": bool(page_token),
        "first_link": _link(path, kept),
        "next": _link(path, kept | {"page_token": next_token}) if next_token else None,
    }


def _link(path: str, parameters: dict[str, Any]) -> str:
    """A URL with the given query parameters, those empty left out (lists repeated)."""
    pairs = [
        (name, item)
        for name, value in parameters.items()
        for item in (value if isinstance(value, list | tuple) else [value])
        if item not in (None, "")
    ]
    return f"{path}?{urlencode(pairs)}" if pairs else path
