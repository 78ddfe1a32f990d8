"""Batches: many fits submitted together (seeds, layers, settings), followed together."""

from typing import Annotated

from fastapi import APIRouter, Header, status
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from app.api import idempotency
from app.api.deps import CallerDep, SettingsDep
from app.api.responses import batch_out
from app.models import Tenant
from app.schemas import BatchCreate, BatchCreated, BatchOut
from app.services import batches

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


@router.get("/{batch_id}", response_model=BatchOut)
async def get_batch(batch_id: str, caller: CallerDep) -> BatchOut:
    return await caller.run(
        lambda session, tenant: batch_out(session, batches.owned_batch(session, tenant, batch_id))
    )


@router.post("/{batch_id}/cancel", response_model=BatchOut)
async def cancel_batch(batch_id: str, caller: CallerDep) -> BatchOut:
    """Queued fits are cancelled at once, running ones stop within one iteration."""
    return await caller.run(
        lambda session, tenant: batch_out(session, batches.cancel(session, tenant, batch_id)), writes=True
    )
