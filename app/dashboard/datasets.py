"""The datasets page (each with its sizes, lengths, ground truth or not, and how many fits use
it) and a dataset's page: its ground truth and its fits."""

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import HTMLResponse
from sqlalchemy.orm import Session

from app.api.deps import SettingsDep
from app.api.problems import Problem
from app.dashboard import queries
from app.dashboard.pages import listed, refusal, render
from app.dashboard.visitor import VisitorDep
from app.models import Fit, Tenant
from app.services import datasets, fits
from app.services.errors import ServiceError

router = APIRouter(include_in_schema=False)


@router.get("/datasets", response_class=HTMLResponse)
async def datasets_page(
    request: Request,
    visitor: VisitorDep,
    settings: SettingsDep,
    page_token: str | None = None,
    page_size: Annotated[int | None, Query(ge=1)] = None,
) -> Response:
    def view(session: Session, tenant: Tenant) -> HTMLResponse:
        try:
            query = datasets.listing(tenant)
            page, pager = listed(session, query, settings, "/datasets", {}, page_token, page_size)
        except Problem as error:
            return refusal(request, tenant, error)
        counts = queries.fit_counts(session, Fit.dataset_id, [d.id for d in page])
        return render(
            request,
            "datasets.html",
            title="datasets",
            tenant=tenant,
            datasets=page,
            counts=counts,
            pager=pager,
        )

    return await visitor.page(view)


@router.get("/datasets/{dataset_id}", response_class=HTMLResponse)
async def dataset_page(
    dataset_id: str,
    request: Request,
    visitor: VisitorDep,
    settings: SettingsDep,
    page_token: str | None = None,
) -> Response:
    def view(session: Session, tenant: Tenant) -> HTMLResponse:
        try:
            dataset = datasets.owned_dataset(session, tenant, dataset_id)
            newest_first = fits.FitSelection(dataset_id=dataset.id, sort="-created_at")
            path = f"/datasets/{dataset.id}"
            page, pager = listed(session, fits.listing(tenant, newest_first), settings, path, {}, page_token)
        except (ServiceError, Problem) as error:
            return refusal(request, tenant, error)
        return render(
            request,
            "dataset.html",
            title=dataset.name,
            tenant=tenant,
            dataset=dataset,
            truth=dataset.ground_truth,
            rows=queries.fit_rows(session, page),
            pager=pager,
            fit_count=queries.fit_counts(session, Fit.dataset_id, [dataset.id])[dataset.id],
        )

    return await visitor.page(view)
