"""The dashboard: sign in with a key (kept in an HttpOnly cookie as a session token, never in a
URL); pages of fits, datasets and batches with paging, sorting and filters; a batch's comparison
of its fits; a fit's spec, timings, plots and controller, followed live, cancelled or deleted.

Server-rendered (Jinja2, app/templates/) with one small script and one style sheet served from
app/static/ (the Content-Security-Policy allows nothing else: no inline script or style). Pages
need a signed-in session (signed out, they send the browser to `/`); their images and the event
stream answer 401 instead. Every POST carries the page's CSRF token."""

import secrets
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import urlencode

from fastapi import APIRouter, Cookie, Form, Query, Request, Response
from fastapi.responses import HTMLResponse, RedirectResponse, StreamingResponse
from fastapi.templating import Jinja2Templates
from sqlalchemy import delete
from sqlalchemy.orm import Session

from app.api import dashboard_format, pagination
from app.api.deps import SessionDep, SettingsDep
from app.api.problems import SERVICE_ERROR_STATUSES, Problem
from app.core.config import Settings
from app.core.security import active_key, digest, tenant_for_key_id
from app.metrics import ABOUT, FILTERABLE, Metric
from app.models import ACTIVE_STATES, DashboardSession, Fit, FitState, Tenant, now
from app.services import analysis, batches, dashboard, datasets, events, fits, plots
from app.services.errors import InvalidError, ServiceError
from robustlqr.params import LAYERS

router = APIRouter(include_in_schema=False)
templates = Jinja2Templates(directory=Path(__file__).parents[2] / "templates")
dashboard_format.install(templates.env)
STATIC = Path(__file__).parents[2] / "static"
STATIC_TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8"}
COOKIE = "rlqr_session"
# Cross-site request forgery: every form carries the value of this cookie, which another site
# can neither read nor set; a POST whose form value does not match it is refused.
CSRF_COOKIE = "rlqr_csrf"
SESSION_LIFETIME = timedelta(hours=12)
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; frame-ancestors 'none'; form-action 'self'",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}
SessionCookie = Annotated[str | None, Cookie(alias=COOKIE)]
CsrfCookie = Annotated[str | None, Cookie(alias=CSRF_COOKIE)]
CsrfField = Annotated[str, Form(alias="csrf")]
PAGE_SIZE = 25
FIT_SORTS = {
    "-created_at": "newest first",
    "created_at": "oldest first",
    "name": "name",
    "state": "state",
    # Validation loss first: what a fit is judged by (the batch page's best fit, unless told).
    **{
        metric.value: f"{ABOUT[metric].label}, lowest first"
        for metric in sorted(FILTERABLE, key=lambda metric: metric is not Metric.VALIDATION_LOSS)
    },
    "layer": "layer",
}
BATCH_SORTS = {"-created_at": "newest first", "created_at": "oldest first", "name": "name"}
METRICS = tuple(Metric)
FIT_PLOTS = tuple(analysis.PlotKind)
PLOT_CAPTIONS = {
    "model_errors": "model errors against the ground truth, per iteration",
    "response": "closed-loop responses on the model and the spread over the set",
    "poles": "closed-loop poles",
}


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


def _signed_in(session: Session, token: str | None) -> Tenant:
    """The session's tenant, for images, streams and forms: signed out is a 401."""
    tenant = _tenant(session, token)
    if tenant is None:
        raise Problem(401, "Unauthorized", "sign in first")
    return tenant


def _page(request: Request, template: str, status: int = 200, **context: Any) -> HTMLResponse:
    csrf = request.cookies.get(CSRF_COOKIE) or secrets.token_urlsafe(32)
    response = templates.TemplateResponse(
        request, template, context | {"csrf": csrf}, status_code=status, headers=SECURITY_HEADERS
    )
    _set_cookie(request, response, CSRF_COOKIE, csrf)
    return response


def _refused(request: Request, tenant: Tenant, error: ServiceError | Problem) -> HTMLResponse:
    """A refusal as a page: what was refused, in words, with the status the API would answer."""
    if isinstance(error, Problem):
        status, title = error.status, error.title
    else:
        status, title = SERVICE_ERROR_STATUSES.get(type(error), 422), error.title
    return _page(request, "error.html", status, title=title.lower(), tenant=tenant, message=error.detail)


def _to_sign_in() -> RedirectResponse:
    return RedirectResponse("/", status_code=303, headers=SECURITY_HEADERS)


def _set_cookie(request: Request, response: Response, name: str, value: str) -> None:
    lifetime = int(SESSION_LIFETIME.total_seconds())
    secure = request.url.scheme == "https"
    response.set_cookie(name, value, max_age=lifetime, httponly=True, samesite="strict", secure=secure)


def _require_csrf(cookie: str | None, field: str) -> None:
    if not cookie or not field or not secrets.compare_digest(cookie, field):
        raise Problem(403, "Forbidden", "the form's CSRF token is missing or stale: reload the page", "csrf")


def _listed(
    session: Session,
    query: Any,
    settings: Settings,
    path: str,
    parameters: dict[str, Any],
    page_token: str | None = None,
    page_size: int | None = None,
) -> tuple[list[Any], dict[str, Any]]:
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


def _words(text: str) -> list[str]:
    """A comma- or semicolon-separated field of a form as its items."""
    return [item.strip() for item in text.replace(";", ",").split(",") if item.strip()]


# --- signing in and out ----------------------------------------------------------------------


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
    if signing_key is None:
        return _page(request, "login.html", 401, title="sign in", tenant=None, error="That key is not valid.")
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
    response = _to_sign_in()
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
    response = _to_sign_in()
    response.delete_cookie(COOKIE)
    return response


@router.get("/static/{name}")
def static(name: str) -> Response:
    """The dashboard's script and style sheet (only the files of app/static/, by name)."""
    path = STATIC / name
    if path.suffix not in STATIC_TYPES or path.name != name or not path.is_file():
        raise Problem(404, "Not found", f"no static file {name}")
    headers = SECURITY_HEADERS | {"Cache-Control": "no-cache"}
    return Response(path.read_bytes(), media_type=STATIC_TYPES[path.suffix], headers=headers)


# --- fits --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FitQuery:
    """The fits page's filters, sort and page, as its form and links carry them."""

    state: str = ""
    layer: str = ""
    tags: str = ""
    dataset_id: str = ""
    batch_id: str = ""
    filter: str = ""
    sort: str = "-created_at"

    def parameters(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}

    def listing(self, tenant: Tenant) -> Any:
        if self.state and self.state not in set(FitState):
            raise InvalidError(f"state must be one of {', '.join(FitState)}", "state")
        if self.layer and self.layer not in LAYERS:
            raise InvalidError(f"layer must be one of {', '.join(LAYERS)}", "layer")
        return fits.listing(
            tenant,
            state=FitState(self.state) if self.state else None,
            layer=self.layer or None,
            dataset_id=self.dataset_id or None,
            batch_id=self.batch_id or None,
            tags=_words(self.tags),
            filters=[f.strip() for f in self.filter.split(";") if f.strip()],
            sort=self.sort or "-created_at",
        )


@router.get("/", response_class=HTMLResponse)
def home(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    token: SessionCookie = None,
    state: str = "",
    layer: str = "",
    tags: str = "",
    dataset_id: str = "",
    batch_id: str = "",
    filter: str = "",
    sort: str = "-created_at",
    page_token: str | None = None,
    page_size: Annotated[int | None, Query(ge=1)] = None,
) -> HTMLResponse:
    tenant = _tenant(session, token)
    if tenant is None:
        return _page(request, "login.html", title="sign in", tenant=None)
    query = FitQuery(state, layer, tags, dataset_id, batch_id, filter, sort)
    recent_datasets, recent_batches = dashboard.choices(session, tenant)
    context: dict[str, Any] = {
        "title": "fits",
        "tenant": tenant,
        "query": query,
        "states": list(FitState),
        "layers": LAYERS,
        "sorts": FIT_SORTS,
        "datasets": recent_datasets,
        "batches": recent_batches,
        "rows": [],
        "pager": None,
    }
    try:
        page, pager = _listed(
            session, query.listing(tenant), settings, "/", query.parameters(), page_token, page_size
        )
    except (ServiceError, Problem) as error:
        return _page(request, "fits.html", 422, error=error.detail, **context)
    context |= {"rows": dashboard.fit_rows(session, page), "pager": pager}
    return _page(request, "fits.html", **context)


@router.get("/fits/{fit_id}", response_class=HTMLResponse)
def fit_page(fit_id: str, request: Request, session: SessionDep, token: SessionCookie = None) -> Response:
    tenant = _tenant(session, token)
    if tenant is None:
        return _to_sign_in()
    return _fit_page(request, session, tenant, fit_id)


def _fit_page(
    request: Request,
    session: Session,
    tenant: Tenant,
    fit_id: str,
    message: str | None = None,
    status: int = 200,
) -> HTMLResponse:
    try:
        detail = dashboard.fit_detail(session, tenant, fit_id)
    except ServiceError as error:
        return _refused(request, tenant, error)
    viewed = analysis.of_fit(session, tenant, fit_id) if detail.controller_exists else None
    kinds = ["model_errors"] if detail.dataset.ground_truth is not None else []
    kinds += ["response", "poles"] if detail.controller_exists else []
    return _page(
        request,
        "fit.html",
        status,
        title=detail.fit.name or detail.fit.id,
        tenant=tenant,
        d=detail,
        fit=detail.fit,
        result=detail.result,
        analysis=viewed,
        expert=viewed.expert if viewed else None,
        plots=[(kind, PLOT_CAPTIONS[kind]) for kind in kinds],
        active=detail.fit.state in ACTIVE_STATES,
        message=message,
    )


@router.post("/fits/{fit_id}/cancel")
def cancel_fit(
    fit_id: str,
    request: Request,
    session: SessionDep,
    token: SessionCookie = None,
    csrf: CsrfField = "",
    csrf_cookie: CsrfCookie = None,
) -> Response:
    _require_csrf(csrf_cookie, csrf)
    tenant = _signed_in(session, token)
    try:
        fits.cancel(session, tenant, fit_id)
    except ServiceError as error:
        session.rollback()
        return _fit_page(request, session, tenant, fit_id, f"Not cancelled: {error.detail}", 409)
    return RedirectResponse(f"/fits/{fit_id}", status_code=303, headers=SECURITY_HEADERS)


@router.post("/fits/{fit_id}/delete")
def delete_fit(
    fit_id: str,
    request: Request,
    session: SessionDep,
    token: SessionCookie = None,
    csrf: CsrfField = "",
    csrf_cookie: CsrfCookie = None,
) -> Response:
    _require_csrf(csrf_cookie, csrf)
    tenant = _signed_in(session, token)
    try:
        fits.remove(session, tenant, fit_id)
    except ServiceError as error:
        session.rollback()
        return _fit_page(request, session, tenant, fit_id, f"Not deleted: {error.detail}", 409)
    return RedirectResponse("/", status_code=303, headers=SECURITY_HEADERS)


@router.get("/fits/{fit_id}/plot.png")
def fit_page_plot(fit_id: str, session: SessionDep, token: SessionCookie = None) -> Response:
    return fit_plot(fit_id, "losses", session, token)


@router.get("/fits/{fit_id}/plots/{kind}.png")
def fit_plot(fit_id: str, kind: str, session: SessionDep, token: SessionCookie = None) -> Response:
    """The fit's plots (losses, model_errors, response, poles), as the API draws them."""
    tenant = _signed_in(session, token)
    if kind not in FIT_PLOTS:
        raise Problem(404, "Not found", f"no plot {kind}; the plots are {', '.join(FIT_PLOTS)}")
    png = analysis.plot(session, tenant, fit_id, analysis.PlotKind(kind))
    return Response(png, media_type="image/png", headers=SECURITY_HEADERS | {"Cache-Control": "no-cache"})


@router.get("/fits/{fit_id}/events")
def fit_page_events(fit_id: str, request: Request, token: SessionCookie = None) -> StreamingResponse:
    """The fit's event stream (as /v1/fits/{id}/events) for the signed-in session: it ends with
    a `revoked` event once the session is no longer valid."""
    database = request.app.state.database
    with database.session() as session:  # not SessionDep: the stream must not hold it open
        fits.owned_fit(session, _signed_in(session, token), fit_id)

    def authorised(session: Session) -> bool:
        return _tenant(session, token) is not None

    headers = SECURITY_HEADERS | {"Cache-Control": "no-cache"}
    stream = events.fit_events(database, fit_id, authorised)
    return StreamingResponse(stream, media_type="text/event-stream", headers=headers)


# --- datasets ----------------------------------------------------------------------------------


@router.get("/datasets", response_class=HTMLResponse)
def datasets_page(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    token: SessionCookie = None,
    page_token: str | None = None,
    page_size: Annotated[int | None, Query(ge=1)] = None,
) -> Response:
    tenant = _tenant(session, token)
    if tenant is None:
        return _to_sign_in()
    try:
        query = dashboard.newest_datasets(tenant)
        page, pager = _listed(session, query, settings, "/datasets", {}, page_token, page_size)
    except Problem as error:
        return _refused(request, tenant, error)
    counts = dashboard.fit_counts(session, Fit.dataset_id, [d.id for d in page])
    return _page(
        request, "datasets.html", title="datasets", tenant=tenant, datasets=page, counts=counts, pager=pager
    )


@router.get("/datasets/{dataset_id}", response_class=HTMLResponse)
def dataset_page(
    dataset_id: str,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    token: SessionCookie = None,
    page_token: str | None = None,
) -> Response:
    tenant = _tenant(session, token)
    if tenant is None:
        return _to_sign_in()
    try:
        dataset = datasets.owned_dataset(session, tenant, dataset_id)
        query = FitQuery(dataset_id=dataset.id)
        path = f"/datasets/{dataset.id}"
        page, pager = _listed(session, query.listing(tenant), settings, path, {}, page_token)
    except (ServiceError, Problem) as error:
        return _refused(request, tenant, error)
    return _page(
        request,
        "dataset.html",
        title=dataset.name,
        tenant=tenant,
        dataset=dataset,
        truth=dataset.ground_truth,
        rows=dashboard.fit_rows(session, page),
        pager=pager,
        fit_count=dashboard.fit_counts(session, Fit.dataset_id, [dataset.id])[dataset.id],
    )


# --- batches -----------------------------------------------------------------------------------


@router.get("/batches", response_class=HTMLResponse)
def batches_page(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    token: SessionCookie = None,
    tags: str = "",
    sort: str = "-created_at",
    page_token: str | None = None,
    page_size: Annotated[int | None, Query(ge=1)] = None,
) -> Response:
    tenant = _tenant(session, token)
    if tenant is None:
        return _to_sign_in()
    context: dict[str, Any] = {
        "title": "batches",
        "tenant": tenant,
        "sorts": BATCH_SORTS,
        "tags": tags,
        "sort": sort,
    }
    try:
        if sort not in set(batches.BatchSort):
            raise InvalidError(f"sort must be one of {', '.join(batches.BatchSort)}", "sort")
        query = batches.listing(tenant, tags=_words(tags), sort=batches.BatchSort(sort))
        kept = {"tags": tags, "sort": sort}
        page, pager = _listed(session, query, settings, "/batches", kept, page_token, page_size)
    except (ServiceError, Problem) as error:
        return _page(request, "batches.html", 422, error=error.detail, batches=[], pager=None, **context)
    ids = [b.id for b in page]
    context |= {"counts": batches.counts_of(session, ids), "pager": pager}
    return _page(request, "batches.html", batches=page, **context)


@router.get("/batches/{batch_id}", response_class=HTMLResponse)
def batch_page(
    batch_id: str,
    request: Request,
    session: SessionDep,
    token: SessionCookie = None,
    best_by: str = Metric.VALIDATION_LOSS,
) -> Response:
    tenant = _tenant(session, token)
    if tenant is None:
        return _to_sign_in()
    return _batch_page(request, session, tenant, batch_id, best_by)


def _batch_page(
    request: Request,
    session: Session,
    tenant: Tenant,
    batch_id: str,
    best_by: str = Metric.VALIDATION_LOSS,
    message: str | None = None,
    status: int = 200,
) -> HTMLResponse:
    try:
        batch = batches.owned_batch(session, tenant, batch_id)
    except ServiceError as error:
        return _refused(request, tenant, error)
    refusal = None
    if best_by not in METRICS:
        refusal, best_by = f"best_by must be one of {', '.join(METRICS)}", Metric.VALIDATION_LOSS
    summary = batches.summary(session, batch, Metric(best_by))
    counts = batches.counts_of(session, [batch.id])[batch.id]
    return _page(
        request,
        "batch.html",
        status if refusal is None else 422,
        title=batch.name or batch.id,
        tenant=tenant,
        batch=batch,
        summary=summary,
        counts=counts,
        active=any(counts[state] for state in ACTIVE_STATES),
        metrics=METRICS,
        best_by=best_by,
        error=refusal,
        message=message,
    )


@router.get("/batches/{batch_id}/plots/losses.png")
def batch_plot(batch_id: str, session: SessionDep, token: SessionCookie = None) -> Response:
    batch = batches.owned_batch(session, _signed_in(session, token), batch_id)
    png = plots.batch_losses(session, batch)
    return Response(png, media_type="image/png", headers=SECURITY_HEADERS | {"Cache-Control": "no-cache"})


@router.post("/batches/{batch_id}/cancel")
def cancel_batch(
    batch_id: str,
    request: Request,
    session: SessionDep,
    token: SessionCookie = None,
    csrf: CsrfField = "",
    csrf_cookie: CsrfCookie = None,
) -> Response:
    _require_csrf(csrf_cookie, csrf)
    tenant = _signed_in(session, token)
    try:
        batches.cancel(session, tenant, batch_id)
    except ServiceError as error:
        session.rollback()
        return _batch_page(
            request, session, tenant, batch_id, message=f"Not cancelled: {error.detail}", status=409
        )
    return RedirectResponse(f"/batches/{batch_id}", status_code=303, headers=SECURITY_HEADERS)
