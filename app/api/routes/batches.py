"""Batches: many fits submitted together (seeds, layers, settings), followed and compared together."""

from typing import Annotated

from fastapi import APIRouter, Header, Query, status
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from sqlalchemy.orm import Session

from app.api import idempotency, pagination
from app.api.deps import CallerDep, SettingsDep
from app.api.responses import batch_detail, batch_outs
from app.metrics import Metric
from app.models import Tenant
from app.schemas import (
    BatchCreate,
    BatchCreated,
    BatchDetail,
    BatchOut,
    BatchSummary,
    LabelsUpdate,
    Page,
)
from app.services import batches, exports, fits
from app.services.batches import BatchSort
from app.services.exports import SummaryFormat

router = APIRouter(prefix="/v1/batches", tags=["batches"])


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=BatchCreated)
async def create_batch(
    body: BatchCreate,
    caller: CallerDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(alias=idempotency.HEADER)] = None,
) -> JSONResponse:
    def create(session: Session, tenant: Tenant) -> tuple[int, BatchCreated, dict[str, str]]:
        batch, fit_ids = batches.create(session, tenant, body, settings)
        return 202, BatchCreated(id=batch.id, fit_ids=fit_ids), {"Location": f"/v1/batches/{batch.id}"}

    digest = idempotency.request_digest("POST", "/v1/batches", body)
    return await caller.run(idempotency.once(idempotency_key, digest, create), writes=True)


@router.get("", response_model=Page[BatchOut])
async def list_batches(
    caller: CallerDep,
    settings: SettingsDep,
    tag: Annotated[list[str], Query(description="batches with this tag; repeat it for all")] = [],  # noqa: B006
    sort: BatchSort = BatchSort.OLDEST,
    page_size: int = Query(default=None, ge=1),
    page_token: str | None = None,
) -> Page[BatchOut]:
    def page(session: Session, tenant: Tenant) -> Page[BatchOut]:
        query = batches.listing(tenant, tags=tag, sort=sort)
        items, token = pagination.fetch(session, query, page_size, page_token, settings)
        return Page[BatchOut](items=batch_outs(session, items), next_page_token=token)

    return await caller.run(page)


@router.get("/{batch_id}", response_model=BatchDetail)
async def get_batch(batch_id: str, caller: CallerDep) -> BatchDetail:
    return await caller.run(
        lambda session, tenant: batch_detail(session, batches.owned_batch(session, tenant, batch_id))
    )


@router.patch("/{batch_id}", response_model=BatchOut)
async def update_batch(batch_id: str, body: LabelsUpdate, caller: CallerDep) -> BatchOut:
    """Rename, retag or annotate a batch: the fields given replace the old ones."""

    def update(session: Session, tenant: Tenant) -> BatchOut:
        batch = batches.owned_batch(session, tenant, batch_id, lock="update")  # one change at a time
        fits.relabel(session, batch, body)
        session.commit()
        return batch_outs(session, [batch])[0]

    return await caller.run(update, writes=True)


@router.get(
    "/{batch_id}/summary",
    response_model=BatchSummary,
    responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}}}},
)
async def get_batch_summary(
    batch_id: str,
    caller: CallerDep,
    best_by: Metric = Metric.VALIDATION_LOSS,
    format: SummaryFormat = SummaryFormat.JSON,
) -> Response:
    """One row per fit: the values it was swept over, K, the final losses and costs, the
    duration; and the best fit by `best_by` (lowest). `format=csv`: the same as CSV, K as JSON
    in its cell."""

    def summarise(session: Session, tenant: Tenant) -> BatchSummary:
        return batches.summary(session, batches.owned_batch(session, tenant, batch_id), best_by)

    found = await caller.run(summarise)
    if format is SummaryFormat.CSV:
        return PlainTextResponse(
            exports.summary_csv(found),
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="{batch_id}-summary.csv"'},
        )
    return JSONResponse(found.model_dump(mode="json"))


@router.post("/{batch_id}/cancel", response_model=BatchDetail)
async def cancel_batch(batch_id: str, caller: CallerDep) -> BatchDetail:
    """Queued fits are cancelled at once, running ones stop at their worker's next progress
    report (1 s by default) and the iteration under way; finished ones stay as they are."""
    return await caller.run(
        lambda session, tenant: batch_detail(session, batches.cancel(session, tenant, batch_id)), writes=True
    )
