"""Batches: many fits submitted together (seeds, layers, settings), followed together."""

import itertools
import math
from typing import Annotated

from fastapi import APIRouter, Header, status
from sqlalchemy import select

from app.api import idempotency
from app.api.deps import CallerDep, SettingsDep, owned
from app.api.limits import ensure_queue_room
from app.api.problems import Problem
from app.api.routes.fits import fit_out, queue_fit
from app.models import FIT_STATES, Batch, Fit, now
from app.schemas import BatchCreate, BatchCreated, BatchOut, FitCreate

router = APIRouter(prefix="/v1/batches", tags=["batches"])


def expand(body: BatchCreate, limit: int) -> list[FitCreate]:
    if (body.fits is None) == (body.spec is None):
        raise Problem(422, "Invalid request", "give either fits, or spec with an optional sweep", "fits")
    if body.fits is not None:
        count, field = len(body.fits), "fits"
    else:
        sweep = body.sweep or {}
        for name in sweep:
            if name not in FitCreate.model_fields:
                raise Problem(
                    422, "Invalid request", f"sweep.{name}: not a field of a fit spec", f"sweep.{name}"
                )
        count, field = math.prod(len(values) for values in sweep.values()), "sweep"
    # Counted before expanding: a sweep's product can be astronomically large.
    if not 1 <= count <= limit:
        raise Problem(422, "Invalid request", f"a batch has 1 to {limit} fits, this one {count}", field)
    if body.fits is not None:
        return body.fits
    names, specs = list(sweep), []
    for values in itertools.product(*(sweep[name] for name in names)):
        try:
            specs.append(FitCreate(**(body.spec.model_dump() | dict(zip(names, values, strict=True)))))
        except ValueError as error:
            raise Problem(422, "Invalid request", f"sweep: {error}", "sweep") from None
    return specs


def owned_batch(session, tenant, batch_id: str) -> Batch:
    return owned(session, tenant, Batch, batch_id, "batch")


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=BatchCreated)
async def create_batch(
    body: BatchCreate,
    caller: CallerDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(alias=idempotency.HEADER)] = None,
):
    def create(session, tenant):
        specs = expand(body, settings.max_batch_fits)
        ensure_queue_room(session, tenant, settings, adding=len(specs))
        batch = Batch(tenant_id=tenant.id, request=body.model_dump(mode="json"))
        session.add(batch)
        session.flush()
        fit_ids = []
        for i, spec in enumerate(specs):
            try:
                fit_ids.append(queue_fit(session, tenant, spec, settings, batch_id=batch.id).id)
            except Problem as problem:
                field = f"fits[{i}].{problem.errors[0]['field']}" if problem.errors else f"fits[{i}]"
                detail = f"fit {i}: {problem.detail}"
                raise Problem(problem.status, problem.title, detail, field, problem.headers) from None
        return 202, BatchCreated(id=batch.id, fit_ids=fit_ids), {"Location": f"/v1/batches/{batch.id}"}

    digest = idempotency.request_digest("POST", "/v1/batches", body)
    return await caller.run(idempotency.once(idempotency_key, digest, create), writes=True)


def batch_out(session, tenant, batch_id: str) -> BatchOut:
    batch = owned_batch(session, tenant, batch_id)
    fits = session.scalars(select(Fit).where(Fit.batch_id == batch.id).order_by(Fit.created_at, Fit.id)).all()
    counts = {state: sum(f.state == state for f in fits) for state in FIT_STATES}
    return BatchOut(id=batch.id, created_at=batch.created_at, counts=counts, fits=[fit_out(f) for f in fits])


@router.get("/{batch_id}", response_model=BatchOut)
async def get_batch(batch_id: str, caller: CallerDep):
    return await caller.run(lambda session, tenant: batch_out(session, tenant, batch_id))


@router.post("/{batch_id}/cancel", response_model=BatchOut)
async def cancel_batch(batch_id: str, caller: CallerDep):
    """Queued fits are cancelled at once, running ones stop within one iteration."""

    def cancel(session, tenant):
        batch = owned_batch(session, tenant, batch_id)
        for fit in session.scalars(
            select(Fit).where(Fit.batch_id == batch.id, Fit.state.in_(("queued", "running")))
        ):
            if fit.state == "queued":
                fit.state, fit.finished_at = "cancelled", now()
            else:
                fit.cancel_requested = True
        session.commit()
        return batch_out(session, tenant, batch_id)

    return await caller.run(cancel, writes=True)
