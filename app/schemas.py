"""Request and response bodies (pydantic v2). The fit spec itself is robustlqr's `FitSpec`."""

from datetime import datetime
from typing import Annotated, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from app.models import FitState
from robustlqr.imitation import FitSpec

Number = Annotated[float, Field(allow_inf_nan=False)]
# Text stored in the database: PostgreSQL's text cannot hold NUL characters.
NO_NUL = r"^[^\x00]*$"
Matrix = Annotated[list[Annotated[list[Number], Field(min_length=1)]], Field(min_length=1)]
T = TypeVar("T")


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TrajectoryIn(Strict):
    states: Annotated[Matrix, Field(min_length=2)] = Field(description="x_0..x_T, (T+1) rows of n numbers")
    actions: Matrix = Field(description="u_0..u_(T-1), T rows of m numbers")


class GroundTruth(Strict):
    """The true uncertain system, for synthetic benchmarks (validation cost, model losses)."""

    A_bar: Matrix
    B_bar: Matrix
    D: Matrix
    sigma: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    Q: Matrix | None = None
    R: Matrix | None = None
    K: Matrix | None = Field(default=None, description="the expert's gain, if known")


class DatasetCreate(Strict):
    name: Annotated[str, Field(min_length=1, max_length=200, pattern=NO_NUL)]
    trajectories: Annotated[list[TrajectoryIn], Field(min_length=1)]
    ground_truth: GroundTruth | None = None


class DatasetOut(BaseModel):
    id: str
    name: str
    n: int
    m: int
    trajectory_count: int
    lengths: list[int]
    has_ground_truth: bool
    created_at: datetime


class Page(BaseModel, Generic[T]):
    items: list[T]
    next_page_token: str | None = None


class FitCreate(FitSpec):
    """A fit spec plus where its data is: a stored dataset, or trajectories inline."""

    dataset_id: Annotated[str, Field(max_length=100, pattern=NO_NUL)] | None = None
    trajectories: Annotated[list[TrajectoryIn], Field(min_length=1)] | None = None
    priority: Annotated[int, Field(ge=-100, le=100)] = 0


class Progress(BaseModel):
    iteration: int
    total: int


class FitOut(BaseModel):
    id: str
    state: FitState
    layer: str
    dataset_id: str
    batch_id: str | None
    progress: Progress
    attempts: int
    max_attempts: int
    error: str | None
    spec: dict
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class IdentificationOut(BaseModel):
    """The least-squares model of the training demonstrations and its confidence set: with
    probability `confidence` (under x' = A x + B u + sigma w, w ~ N(0, I)), [A, B] lies in
    {X : (X - [A_hat, B_hat]) D_hat (X - [A_hat, B_hat])^T <= I}."""

    A_hat: list[list[float]]
    B_hat: list[list[float]]
    sigma_hat: float
    D_hat: list[list[float]]
    D_condition: float | None = Field(description="condition number of D_hat")
    confidence: float
    samples: int = Field(description="steps x_t -> x_(t+1) used")
    rank: int = Field(description="rank of the regressor [x_t; u_t]; n + m when the data identify [A, B]")
    identifiable: bool


class BaselineOut(BaseModel):
    K: list[list[float]] | None = Field(description="null when the method has no gain for these data")
    action_error: float | None


class BaselinesOut(BaseModel):
    behaviour_cloning: BaselineOut = Field(description="K = argmin sum |u - K x|^2 (least squares)")
    identified_lqr: BaselineOut = Field(
        description="the LQR gain of the identified model (A_hat, B_hat, Q, R)"
    )


class ControllerOut(BaseModel):
    fit_id: str
    layer: str
    K: list[list[float]]
    A_bar: list[list[float]]
    B_bar: list[list[float]]
    D: list[list[float]] | None
    sigma: float | None
    Q: list[list[float]]
    R: list[list[float]]
    worst_case_cost: float | None
    spectral_radius: float
    validation_cost: float | None
    warnings: list[str] = Field(
        description="what to know about the gain: worse than both baselines, destabilising the identified"
        " model, never moved, data that do not identify [A, B], a confidence set shrunk to be solvable"
    )
    action_error: float | None = Field(
        description="sqrt(sum |u - K x|^2 / sum |u|^2) over the held-out demonstrations (see action_error_on)"
    )
    action_error_on: str | None = Field(description="validation, or training when none were held out")
    baselines: BaselinesOut | None
    identification: IdentificationOut | None
    uncertainty_radius: float | None = Field(
        description="largest spectral norm of [A, B] - [A_bar, B_bar] over the set D (null without D)"
    )
    relative_uncertainty_radius: float | None = Field(
        description="the same in the fit's normalised units, relative to |[A_bar, B_bar]|"
    )
    D_shrink_factor: float | None = Field(
        description="what the identified D was multiplied by to make the robust program solvable (1: not)"
    )
    started_from: str | None = Field(
        description="where A_bar, B_bar started: the identified model, the model whose LQR gain is the"
        " behaviour-cloned one, or the given values"
    )


class MetricOut(BaseModel):
    iteration: int
    train_loss: float
    validation_loss: float | None
    model_losses: dict[str, float]


class MetricsOut(BaseModel):
    fit_id: str
    items: list[MetricOut]


class BatchCreate(Strict):
    """Either explicit fits, or one spec and a sweep whose cartesian product gives the fits."""

    fits: Annotated[list[FitCreate], Field(min_length=1)] | None = None
    spec: FitCreate | None = None
    sweep: dict[str, Annotated[list, Field(min_length=1)]] | None = None


class BatchCreated(BaseModel):
    id: str
    fit_ids: list[str]


class BatchOut(BaseModel):
    id: str
    created_at: datetime
    counts: dict[str, int]
    fits: list[FitOut]


class EvaluationCreate(Strict):
    """A gain and a system: one model [A, B], or a nominal model with its uncertainty D."""

    K: Matrix
    A: Matrix | None = None
    B: Matrix | None = None
    A_bar: Matrix | None = None
    B_bar: Matrix | None = None
    D: Matrix | None = None
    Q: Matrix | None = None
    R: Matrix | None = None
    sigma: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0


class EvaluationOut(BaseModel):
    spectral_radius: float
    stable: bool
    stationary_cost: float | None = Field(
        description="average cost per step on the nominal model; null if unstable"
    )
    worst_case_bound: float | None = Field(
        default=None,
        description="certified bound over the set (with D); null if no certificate exists, or if"
        " the solver could not settle it (then worst_case_error says why)",
    )
    worst_case_error: str | None = Field(
        default=None, description="why the certificate could not be computed; null when it was, or without D"
    )
