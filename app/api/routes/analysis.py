"""Controller views of a fit: its closed loops as JSON, and its plots."""

from typing import Annotated

from fastapi import APIRouter, Query, Response

from app.api.deps import CallerDep
from app.schemas import AnalysisOut
from app.services import analysis
from app.services.analysis import DEFAULT_HORIZON, DEFAULT_SAMPLES, MAX_HORIZON, MAX_SAMPLES, PlotKind

router = APIRouter(prefix="/v1/fits", tags=["fits"])

Samples = Annotated[
    int,
    Query(
        ge=1,
        le=MAX_SAMPLES,
        description="models drawn from the fit's set D (a fixed seed: the same ones on every call)",
    ),
]
Horizon = Annotated[int, Query(ge=1, le=MAX_HORIZON, description="steps of each closed-loop response")]


@router.get("/{fit_id}/analysis", response_model=AnalysisOut)
async def get_fit_analysis(
    fit_id: str, caller: CallerDep, samples: Samples = DEFAULT_SAMPLES, horizon: Horizon = DEFAULT_HORIZON
) -> AnalysisOut:
    """The controller's closed loop u = K x on the fit's model (A_bar, B_bar): its poles and
    spectral radius, the noise-free responses from each unit initial state and to a unit step on
    each input; with D, the same on `samples` models drawn from the set (the share stable, the
    spread of the spectral radii, the 5/50/95 % percentiles of |x_t| per step); with a dataset's
    ground truth, the expert's gain beside the learned one. 409 until the fit has a controller."""
    return await caller.run(
        lambda session, tenant: analysis.of_fit(session, tenant, fit_id, samples=samples, horizon=horizon)
    )


@router.get(
    "/{fit_id}/plots/{kind}.png", response_class=Response, responses={200: {"content": {"image/png": {}}}}
)
async def get_fit_analysis_plot(
    fit_id: str,
    kind: PlotKind,
    caller: CallerDep,
    samples: Samples = DEFAULT_SAMPLES,
    horizon: Horizon = DEFAULT_HORIZON,
) -> Response:
    """A PNG: `losses` (training and validation loss per iteration), `model_errors` (each
    parameter's and the gain's relative distance to the dataset's ground truth per iteration),
    both for any fit, so far; `response` (the responses of /analysis, with the band over the
    sampled models) and `poles` (the fit's model's, the sampled models' and the expert's poles
    with the unit circle), 409 until the fit has a controller."""
    png = await caller.run(
        lambda session, tenant: analysis.plot(session, tenant, fit_id, kind, samples=samples, horizon=horizon)
    )
    return Response(png, media_type="image/png")
