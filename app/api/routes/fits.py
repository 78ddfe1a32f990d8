"""Fits: queued by the API, run by workers, read back here."""

from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response, status
from fastapi.responses import JSONResponse, StreamingResponse
from sqlalchemy.orm import Session

from app.api import idempotency, pagination
from app.api.deps import CallerDep, SettingsDep
from app.api.responses import fit_out, fit_outs
from app.core.security import tenant_for_key
from app.metrics import FILTERABLE
from app.models import FitState, Tenant, id_pattern
from app.schemas import ControllerOut, FitCreate, FitOut, LabelsUpdate, MetricOut, MetricsOut, Page
from app.services import events, exports, fits
from app.services.exports import ControllerFormat
from robustlqr.params import Layer

router = APIRouter(prefix="/v1/fits", tags=["fits"])


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=FitOut)
async def create_fit(
    body: FitCreate,
    caller: CallerDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(alias=idempotency.HEADER)] = None,
) -> JSONResponse:
    def create(session: Session, tenant: Tenant) -> tuple[int, FitOut, dict[str, str]]:
        fits.ensure_queue_room(session, tenant, settings, adding=1)
        fit = fits.queue_fit(session, tenant, body, settings)
        return 202, fit_out(fit), {"Location": f"/v1/fits/{fit.id}"}

    digest = idempotency.request_digest("POST", "/v1/fits", body)
    return await caller.run(idempotency.once(idempotency_key, digest, create), writes=True)


@router.get("", response_model=Page[FitOut])
async def list_fits(
    caller: CallerDep,
    settings: SettingsDep,
    state: FitState | None = None,
    layer: Layer | None = None,
    dataset_id: Annotated[str | None, Query(pattern=id_pattern("ds"))] = None,
    batch_id: Annotated[str | None, Query(pattern=id_pattern("bat"))] = None,
    tag: Annotated[list[str], Query(description="fits with this tag; repeat it for fits with all")] = [],  # noqa: B006
    filter: Annotated[
        list[str],
        Query(
            description="FIELD OP VALUE, OP one of = != < <= > >=; FIELD a final metric"
            f" ({', '.join(FILTERABLE)}) or spec.PATH (a number or word of the spec: spec.seed,"
            " spec.optimizer.lr, spec.loss); repeat it for all"
        ),
    ] = [],  # noqa: B006
    sort: Annotated[
        str,
        Query(
            description="a FIELD as in filter, or created_at, name, state, layer; - first for"
            " descending; fits without the value come last",
            max_length=200,
        ),
    ] = "created_at",
    page_size: int = Query(default=None, ge=1),
    page_token: str | None = None,
) -> Page[FitOut]:
    selection = fits.FitSelection(
        state=state,
        layer=layer,
        dataset_id=dataset_id,
        batch_id=batch_id,
        tags=tuple(tag),
        filters=tuple(filter),
        sort=sort,
    )

    def page(session: Session, tenant: Tenant) -> Page[FitOut]:
        query = fits.without_tag_objects(fits.listing(tenant, selection))
        items, token = pagination.fetch(session, query, page_size, page_token, settings)
        return Page[FitOut](items=fit_outs(session, items), next_page_token=token)

    return await caller.run(page)


@router.get("/{fit_id}", response_model=FitOut)
async def get_fit(fit_id: str, caller: CallerDep) -> FitOut:
    return await caller.run(lambda session, tenant: fit_out(fits.owned_fit(session, tenant, fit_id)))


@router.patch("/{fit_id}", response_model=FitOut)
async def update_fit(fit_id: str, body: LabelsUpdate, caller: CallerDep) -> FitOut:
    """Rename, retag or annotate a fit (in any state): the fields given replace the old ones."""

    def update(session: Session, tenant: Tenant) -> FitOut:
        fit = fits.owned_fit(session, tenant, fit_id, lock="update")  # one change at a time
        fits.relabel(session, fit, body)
        session.commit()
        return fit_out(fit)

    return await caller.run(update, writes=True)


@router.post("/{fit_id}/cancel", response_model=FitOut)
async def cancel_fit(fit_id: str, caller: CallerDep) -> FitOut:
    """A queued fit is cancelled at once; a running one stops at its worker's next progress
    report (RLQR_PROGRESS_INTERVAL_SECONDS, 1 s by default) and the iteration under way, and
    keeps its parameters then as a partial controller. A finished fit is refused (409)."""

    return await caller.run(
        lambda session, tenant: fit_out(fits.cancel(session, tenant, fit_id)), writes=True
    )


@router.delete("/{fit_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_fit(fit_id: str, caller: CallerDep) -> None:
    """Deletes the fit with its controller and metrics. Refused (409) while it runs: cancel it
    first."""
    await caller.run(lambda session, tenant: fits.remove(session, tenant, fit_id), writes=True)


@router.get(
    "/{fit_id}/controller",
    response_model=ControllerOut,
    responses={
        200: {
            "content": {
                exports.MEDIA_TYPES[ControllerFormat.NPZ]: {},
                exports.MEDIA_TYPES[ControllerFormat.MAT]: {},
            }
        }
    },
)
async def get_controller(
    fit_id: str, caller: CallerDep, format: ControllerFormat = ControllerFormat.JSON
) -> Response:
    """The learned gain and model. `format=npz` (numpy.load) or `format=mat` (MATLAB, scipy.io):
    the same as a file of arrays K, A_bar, B_bar, Q, R (D, sigma and worst_case_cost when the
    fit has them), partial and spectral_radius."""

    def controller(session: Session, tenant: Tenant) -> ControllerOut:
        return fits.controller_out(fits.controller(session, tenant, fit_id), fit_id)

    found = await caller.run(controller)
    if format is ControllerFormat.JSON:
        return JSONResponse(found.model_dump(mode="json"))
    filename = f"{fit_id}-controller.{format.value}"
    return Response(
        exports.controller_file(found, format),
        media_type=exports.MEDIA_TYPES[format],
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.get("/{fit_id}/metrics", response_model=MetricsOut)
async def get_metrics(fit_id: str, caller: CallerDep) -> MetricsOut:
    def metrics(session: Session, tenant: Tenant) -> MetricsOut:
        fits.owned_fit(session, tenant, fit_id)
        items = [
            MetricOut(
                iteration=r.iteration,
                train_loss=r.train_loss,
                validation_loss=r.validation_loss,
                model_losses=r.model_losses,
            )
            for r in fits.metrics(session, fit_id)
        ]
        return MetricsOut(fit_id=fit_id, items=items)

    return await caller.run(metrics)


@router.get(
    "/{fit_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def fit_events(fit_id: str, request: Request, caller: CallerDep) -> StreamingResponse:
    """Server-sent events: `progress` (state, iteration and the new losses) as the fit runs,
    then one `end` event with the final state. If the key that opened the stream is revoked
    while it is open, the stream ends within half a second with one `revoked` event instead,
    `{"error": "the API key was revoked"}`, and nothing more of the fit. If the server shuts
    down, the stream ends within half a second with one `closing` event: connect again."""
    tenant_id = await caller.run(lambda session, tenant: fits.owned_fit(session, tenant, fit_id).tenant_id)
    streams = request.app.state.streams
    streams.refuse_past_the_most(tenant_id)
    stream = events.fit_events(
        request.app.state.database,
        fit_id,
        lambda session: tenant_for_key(session, caller.key) is not None,
        request.app.state.closing,
    )
    return StreamingResponse(
        streams.held(tenant_id, stream), media_type="text/event-stream", headers={"Cache-Control": "no-cache"}
    )


@router.get("/{fit_id}/plot.png", response_class=Response, responses={200: {"content": {"image/png": {}}}})
async def fit_plot(fit_id: str, caller: CallerDep) -> Response:
    """The loss curves so far: training and validation imitation loss per iteration."""

    def plot(session: Session, tenant: Tenant) -> bytes:
        fit = fits.owned_fit(session, tenant, fit_id)
        return fits.loss_plot(fit, fits.metrics(session, fit_id))

    return Response(await caller.run(plot), media_type="image/png")
