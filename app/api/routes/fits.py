"""Fits: queued by the API, run by workers, read back here."""

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Header, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, StreamingResponse
from sqlalchemy.orm import Session

from app.api import idempotency, pagination
from app.api.deps import CallerDep, SettingsDep
from app.api.responses import fit_out
from app.core.security import tenant_for_key
from app.models import TERMINAL_STATES, FitState, Tenant, id_pattern
from app.schemas import ControllerOut, FitCreate, FitOut, MetricOut, MetricsOut, Page
from app.services import fits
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
    page_size: int = Query(default=None, ge=1),
    page_token: str | None = None,
) -> Page[FitOut]:
    def page(session: Session, tenant: Tenant) -> Page[FitOut]:
        query = fits.listing(tenant, state=state, layer=layer, dataset_id=dataset_id, batch_id=batch_id)
        items, token = pagination.fetch(session, query, page_size, page_token, settings)
        return Page[FitOut](items=[fit_out(f) for f in items], next_page_token=token)

    return await caller.run(page)


@router.get("/{fit_id}", response_model=FitOut)
async def get_fit(fit_id: str, caller: CallerDep) -> FitOut:
    return await caller.run(lambda session, tenant: fit_out(fits.owned_fit(session, tenant, fit_id)))


@router.post("/{fit_id}/cancel", response_model=FitOut)
async def cancel_fit(fit_id: str, caller: CallerDep) -> FitOut:
    """A queued fit is cancelled at once; a running one stops within one iteration."""

    return await caller.run(
        lambda session, tenant: fit_out(fits.cancel(session, tenant, fit_id)), writes=True
    )


@router.delete("/{fit_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_fit(fit_id: str, caller: CallerDep) -> None:
    """Deletes the fit with its controller and metrics. Refused (409) while it runs: cancel it
    first."""
    await caller.run(lambda session, tenant: fits.remove(session, tenant, fit_id), writes=True)


@router.get("/{fit_id}/controller", response_model=ControllerOut)
async def get_controller(fit_id: str, caller: CallerDep) -> ControllerOut:
    def controller(session: Session, tenant: Tenant) -> ControllerOut:
        row = fits.controller(session, tenant, fit_id)
        p = row.parameters
        return ControllerOut(
            fit_id=fit_id,
            layer=row.layer,
            K=row.K,
            A_bar=p["A_bar"],
            B_bar=p["B_bar"],
            D=p.get("D"),
            sigma=p.get("sigma"),
            Q=p["Q"],
            R=p["R"],
            worst_case_cost=row.worst_case_cost,
            spectral_radius=row.spectral_radius,
            validation_cost=row.validation_cost,
            warnings=row.warnings,
            **_diagnostics(row.diagnostics),
        )

    return await caller.run(controller)


DIAGNOSTIC_FIELDS = (
    "action_error",
    "action_error_on",
    "baselines",
    "identification",
    "uncertainty_radius",
    "relative_uncertainty_radius",
    "D_shrink_factor",
    "started_from",
)


def _diagnostics(stored: dict[str, Any] | None) -> dict[str, Any]:
    """The controller's diagnostic fields (all null for a result stored before they existed)."""
    return {name: (stored or {}).get(name) for name in DIAGNOSTIC_FIELDS}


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


EVENT_POLL_SECONDS = 0.5
KEY_REVOKED = {"error": "the API key was revoked"}


@router.get(
    "/{fit_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def fit_events(fit_id: str, request: Request, caller: CallerDep) -> StreamingResponse:
    """Server-sent events: `progress` (state, iteration and the new losses) as the fit runs,
    then one `end` event with the final state. If the key that opened the stream is revoked
    while it is open, the stream ends within half a second with one `revoked` event instead,
    `{"error": "the API key was revoked"}`, and nothing more of the fit."""
    await caller.run(lambda session, tenant: fits.owned_fit(session, tenant, fit_id))
    database = request.app.state.database

    def poll(seen: int) -> tuple[dict, list[dict]] | None:
        """`fits.progress_since`, or None once the key is no longer valid: one session and one
        trip to the thread pool for both."""
        with database.session() as session:
            if tenant_for_key(session, caller.key) is None:
                return None
            return fits.progress_since(session, fit_id, seen)

    # Asynchronous, so that a stream waits between polls on the event loop, not in one of the
    # thread pool's threads (which every request shares).
    async def stream() -> AsyncIterator[str]:
        seen = 0
        while True:
            polled = await run_in_threadpool(poll, seen)
            if polled is None:
                yield _event("revoked", KEY_REVOKED)
                return
            fit, losses = polled
            if fit["state"] == "deleted":
                yield _event("end", {"state": "deleted"})
                return
            seen = losses[-1]["iteration"] if losses else seen
            if losses or fit["state"] != FitState.QUEUED:
                progress = {name: fit[name] for name in ("state", "iteration", "total")}
                yield _event("progress", progress | {"losses": losses})
            if fit["state"] in TERMINAL_STATES:
                yield _event("end", {"state": fit["state"], "error": fit["error"]})
                return
            await asyncio.sleep(EVENT_POLL_SECONDS)

    return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"})


def _event(name: str, data: dict[str, Any]) -> str:
    return f"event: {name}\ndata: {json.dumps(data)}\n\n"


@router.get("/{fit_id}/plot.png", response_class=Response, responses={200: {"content": {"image/png": {}}}})
async def fit_plot(fit_id: str, caller: CallerDep) -> Response:
    """The loss curves so far: training and validation imitation loss per iteration."""

    def plot(session: Session, tenant: Tenant) -> bytes:
        fit = fits.owned_fit(session, tenant, fit_id)
        return fits.loss_plot(fit, fits.metrics(session, fit_id))

    return Response(await caller.run(plot), media_type="image/png")
