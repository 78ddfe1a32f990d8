"""Request and response bodies (pydantic v2). The fit spec itself is robustlqr's `FitSpec`."""

from datetime import datetime
from typing import Annotated, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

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
    state: str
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
        default=None, description="certified bound over the set (with D); null if no certificate exists"
    )
