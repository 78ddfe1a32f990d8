"""The batches page (their fits counted by state) and a batch's page: its summary as a table,
the swept fields first and the best fit by the chosen metric starred, its fits' loss curves
overlaid, and cancelling what has not finished."""

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import HTMLResponse
from sqlalchemy.orm import Session

from app.api.deps import SettingsDep
from app.api.problems import Problem
from app.dashboard.pages import listed, png, refusal, render
from app.dashboard.queries import words
from app.dashboard.visitor import CsrfField, VisitorDep, Work, form_action
from app.metrics import Metric
from app.models import ACTIVE_STATES, Tenant
from app.services import batches, plots
from app.services.errors import InvalidError, ServiceError

router = APIRouter(include_in_schema=False)
BATCH_SORTS = {"-created_at": "newest first", "created_at": "oldest first", "name": "name"}
METRICS = tuple(Metric)


@router.get("/batches", response_class=HTMLResponse)
async def batches_page(
    request: Request,
    visitor: VisitorDep,
    settings: SettingsDep,
    tags: str = "",
    sort: str = "-created_at",
    page_token: str | None = None,
    page_size: Annotated[int | None, Query(ge=1)] = None,
) -> Response:
    def view(session: Session, tenant: Tenant) -> HTMLResponse:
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
            query = batches.listing(tenant, tags=words(tags), sort=batches.BatchSort(sort))
            kept = {"tags": tags, "sort": sort}
            page, pager = listed(session, query, settings, "/batches", kept, page_token, page_size)
        except (ServiceError, Problem) as error:
            return render(request, "batches.html", 422, error=error.detail, batches=[], pager=None, **context)
        ids = [b.id for b in page]
        context |= {"counts": batches.counts_of(session, ids), "pager": pager}
        return render(request, "batches.html", batches=page, **context)

    return await visitor.page(view)


@router.get("/batches/{batch_id}", response_class=HTMLResponse)
async def batch_page(
    batch_id: str, request: Request, visitor: VisitorDep, best_by: str = Metric.VALIDATION_LOSS
) -> Response:
    return await visitor.page(_batch_view(request, batch_id, best_by))


def _batch_view(
    request: Request,
    batch_id: str,
    best_by: str = Metric.VALIDATION_LOSS,
    message: str | None = None,
    status: int = 200,
) -> Work[HTMLResponse]:
    """The batch's page, its best fit by `best_by` (`message` above it, answered with `status`;
    422 if `best_by` is no metric), or the refusal to show it."""

    def view(session: Session, tenant: Tenant) -> HTMLResponse:
        try:
            batch = batches.owned_batch(session, tenant, batch_id)
        except ServiceError as error:
            return refusal(request, tenant, error)
        best, invalid = best_by, None
        if best not in METRICS:
            invalid, best = f"best_by must be one of {', '.join(METRICS)}", Metric.VALIDATION_LOSS
        summary = batches.summary(session, batch, Metric(best))
        counts = batches.counts_of(session, [batch.id])[batch.id]
        return render(
            request,
            "batch.html",
            status if invalid is None else 422,
            title=batch.name or batch.id,
            tenant=tenant,
            batch=batch,
            summary=summary,
            counts=counts,
            active=any(counts[state] for state in ACTIVE_STATES),
            metrics=METRICS,
            best_by=best,
            error=invalid,
            message=message,
        )

    return view


@router.get("/batches/{batch_id}/plots/losses.png")
async def batch_plot(batch_id: str, visitor: VisitorDep) -> Response:
    def plot(session: Session, tenant: Tenant) -> bytes:
        return plots.batch_losses(session, batches.owned_batch(session, tenant, batch_id))

    return png(await visitor.run(plot))


@router.post("/batches/{batch_id}/cancel")
async def cancel_batch(
    batch_id: str, request: Request, visitor: VisitorDep, csrf: CsrfField = ""
) -> Response:
    return await form_action(
        visitor,
        csrf,
        lambda session, tenant: batches.cancel(session, tenant, batch_id),
        done=f"/batches/{batch_id}",
        refused=lambda error: _batch_view(
            request, batch_id, message=f"Not cancelled: {error.detail}", status=409
        ),
    )
