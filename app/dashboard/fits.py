"""The fits page (`/`: filters, sort, paging; the sign-in page when signed out) and a fit's page:
its spec, timings, plots and controller, followed live over its event stream, cancelled or
deleted."""

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import HTMLResponse, StreamingResponse
from sqlalchemy.orm import Session

from app.api.deps import SettingsDep
from app.api.problems import Problem
from app.dashboard import queries
from app.dashboard.pages import UNCACHED_HEADERS, listed, png, refusal, render
from app.dashboard.visitor import CsrfField, VisitorDep, Work, form_action
from app.metrics import ABOUT, FILTERABLE, Metric
from app.models import ACTIVE_STATES, FitState, Tenant
from app.services import analysis, events, fits
from app.services.errors import ServiceError
from robustlqr.params import LAYERS

router = APIRouter(include_in_schema=False)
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
FIT_PLOTS = tuple(analysis.PlotKind)
PLOT_CAPTIONS = {
    "model_errors": "model errors against the ground truth, per iteration",
    "response": "closed-loop responses on the model and the spread over the set",
    "poles": "closed-loop poles",
}


@router.get("/", response_class=HTMLResponse)
async def home(
    request: Request,
    visitor: VisitorDep,
    settings: SettingsDep,
    state: str = "",
    layer: str = "",
    tags: str = "",
    dataset_id: str = "",
    batch_id: str = "",
    filter: str = "",
    sort: str = "-created_at",
    page_token: str | None = None,
    page_size: Annotated[int | None, Query(ge=1)] = None,
) -> Response:
    form = queries.FitForm(state, layer, tags, dataset_id, batch_id, filter, sort)

    def view(session: Session, tenant: Tenant) -> HTMLResponse:
        recent_datasets, recent_batches = queries.choices(session, tenant)
        context: dict[str, Any] = {
            "title": "fits",
            "tenant": tenant,
            "form": form,
            "states": list(FitState),
            "layers": LAYERS,
            "sorts": FIT_SORTS,
            "datasets": recent_datasets,
            "batches": recent_batches,
            "rows": [],
            "pager": None,
        }
        try:
            selected = fits.listing(tenant, form.selection())
            page, pager = listed(session, selected, settings, "/", form.parameters(), page_token, page_size)
        except (ServiceError, Problem) as error:
            return render(request, "fits.html", 422, error=error.detail, **context)
        context |= {"rows": queries.fit_rows(session, page), "pager": pager}
        return render(request, "fits.html", **context)

    def sign_in_page() -> HTMLResponse:
        return render(request, "login.html", title="sign in", tenant=None)

    return await visitor.page(view, signed_out=sign_in_page)


@router.get("/fits/{fit_id}", response_class=HTMLResponse)
async def fit_page(fit_id: str, request: Request, visitor: VisitorDep) -> Response:
    return await visitor.page(_fit_view(request, fit_id))


def _fit_view(
    request: Request, fit_id: str, message: str | None = None, status: int = 200
) -> Work[HTMLResponse]:
    """The fit's page (`message` above it, answered with `status`), or the refusal to show it."""

    def view(session: Session, tenant: Tenant) -> HTMLResponse:
        try:
            detail = queries.fit_detail(session, tenant, fit_id)
        except ServiceError as error:
            return refusal(request, tenant, error)
        viewed = analysis.of_fit(session, tenant, fit_id) if detail.controller_exists else None
        kinds = ["model_errors"] if detail.dataset.ground_truth is not None else []
        kinds += ["response", "poles"] if detail.controller_exists else []
        return render(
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

    return view


@router.post("/fits/{fit_id}/cancel")
async def cancel_fit(fit_id: str, request: Request, visitor: VisitorDep, csrf: CsrfField = "") -> Response:
    return await form_action(
        visitor,
        csrf,
        lambda session, tenant: fits.cancel(session, tenant, fit_id),
        done=f"/fits/{fit_id}",
        refused=lambda error: _fit_view(request, fit_id, f"Not cancelled: {error.detail}", 409),
    )


@router.post("/fits/{fit_id}/delete")
async def delete_fit(fit_id: str, request: Request, visitor: VisitorDep, csrf: CsrfField = "") -> Response:
    return await form_action(
        visitor,
        csrf,
        lambda session, tenant: fits.remove(session, tenant, fit_id),
        done="/",
        refused=lambda error: _fit_view(request, fit_id, f"Not deleted: {error.detail}", 409),
    )


@router.get("/fits/{fit_id}/plot.png")
async def fit_page_plot(fit_id: str, visitor: VisitorDep) -> Response:
    return await fit_plot(fit_id, "losses", visitor)


@router.get("/fits/{fit_id}/plots/{kind}.png")
async def fit_plot(fit_id: str, kind: str, visitor: VisitorDep) -> Response:
    """The fit's plots (losses, model_errors, response, poles), as the API draws them."""

    def plot(session: Session, tenant: Tenant) -> bytes:
        if kind not in FIT_PLOTS:
            raise Problem(404, "Not found", f"no plot {kind}; the plots are {', '.join(FIT_PLOTS)}")
        return analysis.plot(session, tenant, fit_id, analysis.PlotKind(kind))

    return png(await visitor.run(plot))


@router.get("/fits/{fit_id}/events")
async def fit_page_events(fit_id: str, request: Request, visitor: VisitorDep) -> StreamingResponse:
    """The fit's event stream (as /v1/fits/{id}/events) for the signed-in session: it ends with
    a `revoked` event once the session is no longer valid. Counted with the tenant's API streams."""
    tenant_id = await visitor.run(lambda session, tenant: fits.owned_fit(session, tenant, fit_id).tenant_id)
    streams = request.app.state.streams
    streams.refuse_past_the_most(tenant_id)
    stream = events.fit_events(
        visitor.database,
        fit_id,
        lambda session: visitor.tenant(session) is not None,
        request.app.state.closing,
    )
    return StreamingResponse(
        streams.held(tenant_id, stream), media_type="text/event-stream", headers=UNCACHED_HEADERS
    )
