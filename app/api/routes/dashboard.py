"""The dashboard: sign in with a key (kept in an HttpOnly cookie as a session token, never in a
URL), see fits and batches, open a fit for its loss plot, gain and model."""

import secrets
from datetime import timedelta
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Cookie, Form, Request, Response
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.templating import Jinja2Templates
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.api.deps import SessionDep
from app.api.problems import Problem
from app.core.security import active_key, digest, tenant_for_key_id
from app.models import Batch, DashboardSession, Fit, FitResult, Tenant, now
from app.services import batches, fits

router = APIRouter(include_in_schema=False)
templates = Jinja2Templates(directory=Path(__file__).parents[2] / "templates")
COOKIE = "rlqr_session"
# Cross-site request forgery: every form carries the value of this cookie, which another site
# can neither read nor set; a POST whose form value does not match it is refused.
CSRF_COOKIE = "rlqr_csrf"
SESSION_LIFETIME = timedelta(hours=12)
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; style-src 'self' 'unsafe-inline'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}
SessionCookie = Annotated[str | None, Cookie(alias=COOKIE)]
CsrfCookie = Annotated[str | None, Cookie(alias=CSRF_COOKIE)]
CsrfField = Annotated[str, Form(alias="csrf")]


def _tenant(session: Session, token: str | None) -> Tenant | None:
    if not token:
        return None
    signed_in = session.get(DashboardSession, digest(token))
    if signed_in is None or signed_in.expires_at < now():
        return None
    # `revoke_key` deletes a key's sessions as it revokes it; checking the key here as well keeps
    # a session from outliving a key revoked any other way (an older `rlqr`, SQL by hand).
    tenant = tenant_for_key_id(session, signed_in.api_key_id)
    if tenant is None:
        session.delete(signed_in)
        session.commit()
    return tenant


def _page(request: Request, template: str, **context: Any) -> HTMLResponse:
    csrf = request.cookies.get(CSRF_COOKIE) or secrets.token_urlsafe(32)
    response = templates.TemplateResponse(
        request, template, context | {"csrf": csrf}, headers=SECURITY_HEADERS
    )
    _set_cookie(request, response, CSRF_COOKIE, csrf)
    return response


def _set_cookie(request: Request, response: Response, name: str, value: str) -> None:
    lifetime = int(SESSION_LIFETIME.total_seconds())
    secure = request.url.scheme == "https"
    response.set_cookie(name, value, max_age=lifetime, httponly=True, samesite="strict", secure=secure)


def _require_csrf(cookie: str | None, field: str) -> None:
    if not cookie or not field or not secrets.compare_digest(cookie, field):
        raise Problem(403, "Forbidden", "the form's CSRF token is missing or stale: reload the page", "csrf")


@router.get("/", response_class=HTMLResponse)
def home(request: Request, session: SessionDep, token: SessionCookie = None) -> HTMLResponse:
    tenant = _tenant(session, token)
    if tenant is None:
        return _page(request, "login.html", title="sign in", tenant=None)
    recent_fits = session.scalars(
        select(Fit).where(Fit.tenant_id == tenant.id).order_by(Fit.created_at.desc()).limit(100)
    ).all()
    recent_batches = []
    for batch in session.scalars(
        select(Batch).where(Batch.tenant_id == tenant.id).order_by(Batch.created_at.desc()).limit(20)
    ):
        states = session.scalars(select(Fit.state).where(Fit.batch_id == batch.id))
        recent_batches.append((batch, batches.state_counts(states)))
    return _page(request, "fits.html", title="fits", tenant=tenant, fits=recent_fits, batches=recent_batches)


@router.post("/login")
def login(
    request: Request,
    session: SessionDep,
    key: Annotated[str, Form()],
    csrf: CsrfField = "",
    csrf_cookie: CsrfCookie = None,
) -> Response:
    _require_csrf(csrf_cookie, csrf)
    signing_key = active_key(session, key)
    response: Response
    if signing_key is None:
        response = _page(request, "login.html", title="sign in", tenant=None, error="That key is not valid.")
        response.status_code = 401
        return response
    token = secrets.token_urlsafe(32)
    session.add(
        DashboardSession(
            digest=digest(token),
            tenant_id=signing_key.tenant_id,
            api_key_id=signing_key.id,
            expires_at=now() + SESSION_LIFETIME,
        )
    )
    session.commit()
    response = RedirectResponse("/", status_code=303, headers=SECURITY_HEADERS)
    _set_cookie(request, response, COOKIE, token)
    return response


@router.post("/logout")
def logout(
    session: SessionDep, token: SessionCookie = None, csrf: CsrfField = "", csrf_cookie: CsrfCookie = None
) -> RedirectResponse:
    _require_csrf(csrf_cookie, csrf)
    if token:
        session.execute(delete(DashboardSession).where(DashboardSession.digest == digest(token)))
        session.commit()
    response = RedirectResponse("/", status_code=303, headers=SECURITY_HEADERS)
    response.delete_cookie(COOKIE)
    return response


def _owned_fit(session: Session, token: str | None, fit_id: str) -> tuple[Tenant, Fit]:
    tenant = _tenant(session, token)
    if tenant is None:
        raise Problem(401, "Unauthorized", "sign in first")
    return tenant, fits.owned_fit(session, tenant, fit_id)


@router.get("/fits/{fit_id}", response_class=HTMLResponse)
def fit_page(fit_id: str, request: Request, session: SessionDep, token: SessionCookie = None) -> Response:
    if _tenant(session, token) is None:
        return RedirectResponse("/", status_code=303)
    tenant, fit = _owned_fit(session, token, fit_id)
    return _page(
        request, "fit.html", title=fit.id, tenant=tenant, fit=fit, result=session.get(FitResult, fit.id)
    )


@router.get("/fits/{fit_id}/plot.png")
def fit_page_plot(fit_id: str, session: SessionDep, token: SessionCookie = None) -> Response:
    _, fit = _owned_fit(session, token, fit_id)
    plot = fits.loss_plot(fit, fits.metrics(session, fit_id))
    return Response(plot, media_type="image/png", headers=SECURITY_HEADERS)
