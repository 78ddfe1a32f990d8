"""The service's JSON bodies as typed dictionaries (what the client's methods return).

They are plain `dict`s at run time (`fit["state"]`, `json.dumps(fit)` work), typed for editors
and mypy. Times are ISO 8601 strings as the service sends them; matrices are lists of rows.
`openapi.yaml` describes every field.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal, TypedDict

FitState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
Layer = Literal["robust", "lmi", "dare", "finite_horizon"]
ExportFormat = Literal["npz", "json", "mat"]
TERMINAL_STATES: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})

Matrix = list[list[float]]
# What the client takes as a matrix: nested sequences, or anything with `tolist()` (a NumPy
# array, a torch tensor).
MatrixLike = Sequence[Sequence[float]] | Any


class FieldErrorJSON(TypedDict):
    field: str
    message: str


class DatasetJSON(TypedDict):
    id: str
    name: str
    n: int
    m: int
    trajectory_count: int
    lengths: list[int]
    has_ground_truth: bool
    created_at: str


class ProgressJSON(TypedDict):
    iteration: int
    total: int
    phase: str | None


class FitJSON(TypedDict):
    id: str
    name: str | None
    tags: list[str]
    notes: str
    state: FitState
    layer: Layer
    dataset_id: str
    batch_id: str | None
    progress: ProgressJSON
    attempts: int
    max_attempts: int
    error: str | None
    spec: dict[str, Any]
    created_at: str
    started_at: str | None
    finished_at: str | None
    duration_seconds: float | None


class BaselineJSON(TypedDict):
    K: Matrix | None
    action_error: float | None


class WarningJSON(TypedDict):
    code: str
    message: str


class CandidateJSON(TypedDict):
    """One gain judged on the evaluation set (ControllerJSON.robustness)."""

    name: str
    K: Matrix | None
    action_error: float | None
    certified_worst_case_cost: float | None
    certificate_error: str | None
    stable_fraction: float | None
    cost_quantiles: dict[str, float | None] | None
    true_cost: float | None
    true_stable: bool | None
    note: str | None


class RobustnessJSON(TypedDict):
    set: dict[str, Any]
    samples: int
    objective: str
    candidates: list[CandidateJSON]
    recommended: str
    recommendation_reason: str
    left_out: list[str]
    largest_certifiable_radius: float | None
    largest_certifiable_confidence: float | None


class ControllerJSON(TypedDict):
    """A fit's result: the gain K (u = K x), the learned model and set, how good K is."""

    fit_id: str
    layer: Layer
    partial: bool
    K: Matrix
    A_bar: Matrix
    B_bar: Matrix
    D: Matrix | None
    sigma: float | None
    Q: Matrix
    R: Matrix
    worst_case_cost: float | None
    spectral_radius: float
    validation_cost: float | None
    warnings: list[WarningJSON]
    action_error: float | None
    action_error_on: str | None
    baselines: dict[str, BaselineJSON] | None
    identification: dict[str, Any] | None
    uncertainty_radius: float | None
    relative_uncertainty_radius: float | None
    D_shrink_factor: float | None
    started_from: str | None
    robustness: RobustnessJSON | None
    backoffs: list[dict[str, Any]] | None
    data_checks: dict[str, Any] | None
    best_iteration: int | None
    steps_shortened: int | None
    steps_rejected: int | None


class MetricJSON(TypedDict):
    iteration: int
    train_loss: float
    validation_loss: float | None
    model_losses: dict[str, float]


class FitEventJSON(TypedDict):
    """One server-sent event of a fit: `event` is progress, end or revoked."""

    event: str
    data: dict[str, Any]


class StateCountsJSON(TypedDict):
    queued: int
    running: int
    succeeded: int
    failed: int
    cancelled: int


class BatchCreatedJSON(TypedDict):
    id: str
    fit_ids: list[str]


class BatchJSON(TypedDict):
    id: str
    name: str | None
    tags: list[str]
    notes: str
    created_at: str
    counts: StateCountsJSON
    fit_count: int


class BatchDetailJSON(BatchJSON):
    fits: list[FitJSON]


class SummaryRowJSON(TypedDict):
    fit_id: str
    name: str | None
    state: FitState
    values: dict[str, Any]
    K: Matrix | None
    train_loss: float | None
    validation_loss: float | None
    worst_case_cost: float | None
    validation_cost: float | None
    spectral_radius: float | None
    duration_seconds: float | None
    iterations: int


class BatchSummaryJSON(TypedDict):
    """One row per fit of a batch, the spec fields swept between them, and the best fit."""

    batch_id: str
    swept: list[str]
    best_by: str
    best_fit_id: str | None
    rows: list[SummaryRowJSON]


class EvaluationJSON(TypedDict):
    """A stored evaluation: what was evaluated (`request`, as given or taken from the fit) and
    the answer."""

    id: str
    fit_id: str | None
    created_at: str
    request: dict[str, Any]
    spectral_radius: float
    stable: bool
    stationary_cost: float | None
    worst_case_bound: float | None
    worst_case_error: str | None
