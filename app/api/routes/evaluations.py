"""Evaluations: how a given gain behaves on a given system, answered at once."""

from fastapi import APIRouter, Request

from app.api.deps import CallerDep, SettingsDep
from app.schemas import EvaluationCreate, EvaluationOut
from app.services.evaluations import checked_model

router = APIRouter(prefix="/v1/evaluations", tags=["evaluations"])


@router.post("", response_model=EvaluationOut)
async def create_evaluation(
    body: EvaluationCreate, request: Request, caller: CallerDep, settings: SettingsDep
) -> EvaluationOut:
    """The gain's spectral radius and stationary cost on the model, and with D its certified
    worst-case bound over the set. 503 with Retry-After while this API process has as many
    evaluations queued or running as it takes."""
    # The session only authenticates; the numerics go to the evaluation processes.
    model = await caller.run(lambda session, tenant: checked_model(body, settings))
    return await request.app.state.evaluations.run(model)
