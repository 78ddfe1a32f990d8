"""Fits: queued by the API, run by workers, read back here."""

import asyncio
import io
import json
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse
from sqlalchemy import bindparam, delete, select

from app.api import idempotency, pagination
from app.api.deps import CallerDep, SettingsDep, owned
from app.api.limits import ensure_queue_room
from app.api.problems import Problem
from app.api.routes.datasets import store_dataset
from app.models import TERMINAL_STATES, Dataset, Fit, FitMetric, FitResult, FitState, id_pattern, now
from app.schemas import ControllerOut, FitCreate, FitOut, MetricOut, MetricsOut, Page, Progress
from robustlqr.imitation import FitSpec, SpecError
from robustlqr.imitation.spec import Layer

router = APIRouter(prefix="/v1/fits", tags=["fits"])
PLACEMENT_FIELDS = {"dataset_id", "trajectories", "priority"}


def fit_out(fit: Fit) -> FitOut:
    return FitOut(
        id=fit.id,
        state=fit.state,
        layer=fit.layer,
        dataset_id=fit.dataset_id,
        batch_id=fit.batch_id,
        progress=Progress(iteration=fit.iteration, total=fit.total),
        attempts=fit.attempts,
        max_attempts=fit.max_attempts,
        error=fit.error,
        spec=fit.spec,
        created_at=fit.created_at,
        started_at=fit.started_at,
        finished_at=fit.finished_at,
    )


def owned_fit(session, tenant, fit_id: str) -> Fit:
    return owned(session, tenant, Fit, fit_id, "fit")


def queue_fit(session, tenant, body: FitCreate, settings, batch_id: str | None = None) -> Fit:
    """Validate the spec against its data and add (not commit) a queued fit."""
    if (body.dataset_id is None) == (body.trajectories is None):
        raise Problem(422, "Invalid request", "give exactly one of dataset_id and trajectories", "dataset_id")
    if body.dataset_id is not None:
        dataset = owned(session, tenant, Dataset, body.dataset_id, "dataset", field="dataset_id")
    else:
        dataset = store_dataset(session, tenant, "inline trajectories", body.trajectories, None, settings)
    spec = FitSpec(**body.model_dump(exclude=PLACEMENT_FIELDS))
    try:
        spec.check_dimensions(dataset.n, dataset.m)
    except SpecError as error:
        raise Problem(422, "Invalid fit spec", str(error), error.field) from None
    fit = Fit(
        tenant_id=tenant.id,
        dataset_id=dataset.id,
        batch_id=batch_id,
        spec=spec.model_dump(mode="json"),
        layer=spec.layer,
        priority=body.priority,
        max_attempts=settings.max_attempts,
        total=spec.iterations,
    )
    session.add(fit)
    session.flush()
    return fit


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=FitOut)
async def create_fit(
    body: FitCreate,
    caller: CallerDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(alias=idempotency.HEADER)] = None,
):
    def create(session, tenant):
        ensure_queue_room(session, tenant, settings, adding=1)
        fit = queue_fit(session, tenant, body, settings)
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
):
    def page(session, tenant):
        query = select(Fit).where(Fit.tenant_id == tenant.id)
        for column, value in (
            (Fit.state, state),
            (Fit.layer, layer),
            (Fit.dataset_id, dataset_id),
            (Fit.batch_id, batch_id),
        ):
            if value is not None:
                query = query.where(column == value)
        items, token = pagination.fetch(
            session, query.order_by(Fit.created_at, Fit.id), page_size, page_token, settings
        )
        return Page[FitOut](items=[fit_out(f) for f in items], next_page_token=token)

    return await caller.run(page)


@router.get("/{fit_id}", response_model=FitOut)
async def get_fit(fit_id: str, caller: CallerDep):
    return await caller.run(lambda session, tenant: fit_out(owned_fit(session, tenant, fit_id)))


@router.post("/{fit_id}/cancel", response_model=FitOut)
async def cancel_fit(fit_id: str, caller: CallerDep):
    """A queued fit is cancelled at once; a running one stops within one iteration."""

    def cancel(session, tenant):
        fit = owned_fit(session, tenant, fit_id)
        if fit.state == "queued":
            fit.state, fit.finished_at = "cancelled", now()
        elif fit.state == "running":
            fit.cancel_requested = True
        session.commit()
        return fit_out(fit)

    return await caller.run(cancel, writes=True)


@router.delete("/{fit_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_fit(fit_id: str, caller: CallerDep):
    def remove(session, tenant):
        fit = owned_fit(session, tenant, fit_id)
        if fit.state == "running":
            raise Problem(409, "Conflict", "the fit is running: cancel it first")
        session.execute(delete(Fit).where(Fit.id == fit_id))
        session.commit()

    await caller.run(remove, writes=True)


# Built once (the route clients poll hardest): the fit's state and its result, in one query
# that reads columns, not objects.
_fits, _results = Fit.__table__, FitResult.__table__
CONTROLLER_OF_FIT = (
    select(
        _fits.c.state,
        _fits.c.layer,
        _results.c.fit_id.label("result_id"),
        _results.c.K,
        _results.c.parameters,
        _results.c.worst_case_cost,
        _results.c.spectral_radius,
        _results.c.validation_cost,
        _results.c.warnings,
        _results.c.diagnostics,
    )
    .select_from(_fits.outerjoin(_results))
    .where(_fits.c.id == bindparam("fit_id"), _fits.c.tenant_id == bindparam("tenant_id"))
)


@router.get("/{fit_id}/controller", response_model=ControllerOut)
async def get_controller(fit_id: str, caller: CallerDep):
    def controller(session, tenant):
        row = (
            session.connection()
            .execute(CONTROLLER_OF_FIT, {"fit_id": fit_id, "tenant_id": tenant.id})
            .first()
        )
        if row is None:
            raise Problem(404, "Not found", f"no fit {fit_id}")
        if row.state != "succeeded" or row.result_id is None:
            raise Problem(
                409, "Conflict", f"the fit is {row.state}: a controller exists once it has succeeded"
            )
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


def _diagnostics(stored: dict | None) -> dict:
    """The controller's diagnostic fields (all null for a result stored before they existed)."""
    return {name: (stored or {}).get(name) for name in DIAGNOSTIC_FIELDS}


@router.get("/{fit_id}/metrics", response_model=MetricsOut)
async def get_metrics(fit_id: str, caller: CallerDep):
    def metrics(session, tenant):
        owned_fit(session, tenant, fit_id)
        rows = session.scalars(
            select(FitMetric).where(FitMetric.fit_id == fit_id).order_by(FitMetric.iteration)
        ).all()
        items = [
            MetricOut(
                iteration=r.iteration,
                train_loss=r.train_loss,
                validation_loss=r.validation_loss,
                model_losses=r.model_losses,
            )
            for r in rows
        ]
        return MetricsOut(fit_id=fit_id, items=items)

    return await caller.run(metrics)


EVENT_POLL_SECONDS = 0.5


def progress_since(database, fit_id: str, seen: int) -> tuple[dict, list[dict]]:
    """The fit's state now ({"state": "deleted"} if it is gone) and its losses after iteration `seen`."""
    with database.session() as session:
        fit = session.get(Fit, fit_id)
        if fit is None:
            return {"state": "deleted"}, []
        rows = session.scalars(
            select(FitMetric)
            .where(FitMetric.fit_id == fit_id, FitMetric.iteration > seen)
            .order_by(FitMetric.iteration)
        ).all()
        losses = [
            {"iteration": r.iteration, "train_loss": r.train_loss, "validation_loss": r.validation_loss}
            for r in rows
        ]
        state = {"state": fit.state, "iteration": fit.iteration, "total": fit.total, "error": fit.error}
        return state, losses


@router.get(
    "/{fit_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def fit_events(fit_id: str, request: Request, caller: CallerDep):
    """Server-sent events: `progress` (state, iteration and the new losses) as the fit runs,
    then one `end` event with the final state."""
    await caller.run(lambda session, tenant: owned_fit(session, tenant, fit_id))
    database = request.app.state.database

    # Asynchronous, so that a stream waits between polls on the event loop, not in one of the
    # thread pool's threads (which every request shares).
    async def stream():
        seen = 0
        while True:
            fit, losses = await run_in_threadpool(progress_since, database, fit_id, seen)
            if fit["state"] == "deleted":
                yield _event("end", {"state": "deleted"})
                return
            seen = losses[-1]["iteration"] if losses else seen
            if losses or fit["state"] != "queued":
                progress = {name: fit[name] for name in ("state", "iteration", "total")}
                yield _event("progress", progress | {"losses": losses})
            if fit["state"] in TERMINAL_STATES:
                yield _event("end", {"state": fit["state"], "error": fit["error"]})
                return
            await asyncio.sleep(EVENT_POLL_SECONDS)

    return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"})


def _event(name: str, data: dict) -> str:
    return f"event: {name}\ndata: {json.dumps(data)}\n\n"


@router.get("/{fit_id}/plot.png", response_class=Response, responses={200: {"content": {"image/png": {}}}})
async def fit_plot(fit_id: str, caller: CallerDep):
    """The loss curves so far: training and validation imitation loss per iteration."""

    def plot(session, tenant):
        fit = owned_fit(session, tenant, fit_id)
        rows = session.scalars(
            select(FitMetric).where(FitMetric.fit_id == fit_id).order_by(FitMetric.iteration)
        ).all()
        return loss_plot(fit, rows)

    return Response(await caller.run(plot), media_type="image/png")


def loss_plot(fit: Fit, rows) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 3.5))
    iterations = [r.iteration for r in rows]
    axis.plot(iterations, [r.train_loss for r in rows], label="training loss")
    validation = [(r.iteration, r.validation_loss) for r in rows if r.validation_loss is not None]
    if validation:
        axis.plot(*zip(*validation, strict=True), label="validation loss")
    if rows and min(r.train_loss for r in rows) > 0:
        axis.set_yscale("log")
    axis.set_xlabel("iteration")
    axis.set_title(f"{fit.id} ({fit.layer}, {fit.state})", fontsize=9)
    axis.legend()
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    return buffer.getvalue()
