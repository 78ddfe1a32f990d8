"""Evaluations: how a given gain behaves on a given system, answered at once."""

from fastapi import APIRouter

from app.api.deps import CallerDep, SettingsDep
from app.schemas import EvaluationCreate, EvaluationOut
from app.services.evaluations import evaluation

router = APIRouter(prefix="/v1/evaluations", tags=["evaluations"])


@router.post("", response_model=EvaluationOut)
async def create_evaluation(
    body: EvaluationCreate, caller: CallerDep, settings: SettingsDep
) -> EvaluationOut:
    # The evaluation reads no table: the session only authenticates, the thread keeps the
    # numerics off the event loop.
    return await caller.run(lambda session, tenant: evaluation(body, settings))
