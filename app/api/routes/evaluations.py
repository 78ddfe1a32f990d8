"""Evaluations: how a given gain behaves on a given system, answered at once and kept."""

from fastapi import APIRouter, Query, Request
from sqlalchemy.orm import Session

from app.api import pagination
from app.api.deps import CallerDep, SettingsDep
from app.models import Tenant
from app.schemas import EvaluationCreate, EvaluationOut, Page
from app.services import evaluations, fits

router = APIRouter(prefix="/v1/evaluations", tags=["evaluations"])


@router.post("", response_model=EvaluationOut)
async def create_evaluation(
    body: EvaluationCreate, request: Request, caller: CallerDep, settings: SettingsDep
) -> EvaluationOut:
    """The gain's spectral radius and stationary cost on the model, and with D its certified
    worst-case bound over the set. With fit_id, what the body leaves out is that fit's (its K,
    A_bar, B_bar, D, Q, R, sigma), and the evaluation is listed with the fit's. 429 with
    Retry-After while the tenant has as many evaluations queued or running in this API process as
    it may (RLQR_MAX_EVALUATIONS_PER_TENANT), 503 while the process has as many as it takes."""

    def model(session: Session, tenant: Tenant) -> tuple[evaluations.Model, str]:
        fit = None
        if body.fit_id is not None:
            fits.owned_fit(session, tenant, body.fit_id, field="fit_id")
            fit = fits.controller_out(fits.controller(session, tenant, body.fit_id), body.fit_id)
        return evaluations.checked_model(body, settings, fit), tenant.id

    # The session only authenticates and reads; the numerics go to the evaluation processes.
    checked, tenant_id = await caller.run(model)
    result = await request.app.state.evaluations.run(checked, tenant_id)

    def store(session: Session, tenant: Tenant) -> EvaluationOut:
        stored = evaluations.stored(session, tenant, body.fit_id, checked, result)
        session.commit()
        return stored

    return await caller.run(store, writes=True)


@router.get("", response_model=Page[EvaluationOut])
async def list_evaluations(
    caller: CallerDep,
    settings: SettingsDep,
    fit_id: str | None = Query(default=None, max_length=100, description="only this fit's evaluations"),
    page_size: int = Query(default=None, ge=1),
    page_token: str | None = None,
) -> Page[EvaluationOut]:
    def page(session: Session, tenant: Tenant) -> Page[EvaluationOut]:
        query = evaluations.listing(tenant, fit_id)
        items, token = pagination.fetch(session, query, page_size, page_token, settings)
        return Page[EvaluationOut](
            items=[evaluations.evaluation_out(e) for e in items], next_page_token=token
        )

    return await caller.run(page)


@router.get("/{evaluation_id}", response_model=EvaluationOut)
async def get_evaluation(evaluation_id: str, caller: CallerDep) -> EvaluationOut:
    return await caller.run(
        lambda session, tenant: evaluations.evaluation_out(
            evaluations.owned_evaluation(session, tenant, evaluation_id)
        )
    )
