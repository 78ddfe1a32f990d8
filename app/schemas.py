"""Request and response bodies (pydantic v2). The fit spec itself is robustlqr's `FitSpec`."""

import re
from datetime import datetime
from typing import Annotated, Any, Generic, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, create_model, field_validator

from app.metrics import ABOUT, Metric
from app.models import FitState
from robustlqr.imitation import FitSpec
from robustlqr.params import Layer

Number = Annotated[float, Field(allow_inf_nan=False)]
# Text stored in the database: PostgreSQL's text cannot hold NUL characters.
NO_NUL = r"^[^\x00]*$"
Matrix = Annotated[list[Annotated[list[Number], Field(min_length=1)]], Field(min_length=1)]
T = TypeVar("T")


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# What a label (a name, a tag) may not hold: control characters (a terminal escape in a name
# that `rlqr fit list` prints, a line break) and the invisible or reordering ones (zero-width
# space, word joiner, byte-order mark, bidirectional embeddings, overrides and isolates), which
# make two labels that look alike differ. Joiners that scripts and emoji need (U+200C, U+200D)
# and the directional marks (U+200E, U+200F) are kept. Notes are free text: lines and tabs, but
# no other control character. Each is a pattern in the OpenAPI document, and checked by
# `_refuse` to name the character in the error.
UNSAFE_IN_LABELS = r"\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff"
UNSAFE_IN_NOTES = r"\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f"


def _refuse(unsafe: str, what: str) -> AfterValidator:
    found = re.compile(f"[{unsafe}]")

    def check(text: str) -> str:
        if (match := found.search(text)) is not None:
            raise ValueError(
                f"{what} may not hold U+{ord(match.group()):04X} (at {match.start()}): {UNSAFE_WHY}"
            )
        return text

    return AfterValidator(check)


UNSAFE_WHY = "control characters and invisible or reordering ones are refused"
LABEL = f"^[^{UNSAFE_IN_LABELS}]*$"
Name = Annotated[
    str,
    Field(min_length=1, max_length=200, json_schema_extra={"pattern": LABEL}),
    _refuse(UNSAFE_IN_LABELS, "a name"),
]
Tag = Annotated[
    str,
    Field(
        min_length=1,
        max_length=64,
        pattern=r"^\S(.*\S)?$",
        json_schema_extra={
            "pattern": f"^[^{UNSAFE_IN_LABELS}\\s]([^{UNSAFE_IN_LABELS}]*[^{UNSAFE_IN_LABELS}\\s])?$"
        },
    ),
    _refuse(UNSAFE_IN_LABELS, "a tag"),
]
Tags = Annotated[list[Tag], Field(max_length=20, description="labels to find it by; kept sorted, once each")]
Notes = Annotated[
    str,
    Field(max_length=10_000, json_schema_extra={"pattern": f"^[^{UNSAFE_IN_NOTES}]*$"}),
    _refuse(UNSAFE_IN_NOTES, "notes"),
]


def _unique_sorted(tags: list[str] | None) -> list[str] | None:
    return None if tags is None else sorted(set(tags))


class Labels(BaseModel):
    """What a user calls a fit or a batch; no effect on what it computes."""

    name: Name | None = Field(default=None, description="a name to show and sort by")
    tags: Tags = Field(default_factory=list)
    notes: Notes = Field(default="", description="free text")

    _tags = field_validator("tags")(_unique_sorted)


class LabelsUpdate(Strict):
    """New labels: the fields given replace the old ones (name null clears it), the rest stay."""

    name: Name | None = Field(default=None, description="the new name; null clears it")
    tags: Tags | None = Field(default=None, description="the new tags (all of them)")
    notes: Notes | None = Field(default=None, description="the new notes")

    _tags = field_validator("tags")(_unique_sorted)


class TrajectoryIn(Strict):
    states: Annotated[Matrix, Field(min_length=2)] = Field(description="x_0..x_T, (T+1) rows of n numbers")
    actions: Matrix = Field(description="u_0..u_(T-1), T rows of m numbers")


class GroundTruth(Strict):
    """The true uncertain system, for synthetic benchmarks (validation cost, model losses)."""

    A_bar: Matrix = Field(description="the true nominal A, n x n")
    B_bar: Matrix = Field(description="the true nominal B, n x m")
    D: Matrix = Field(description="the true uncertainty set, (n + m) x (n + m), positive definite")
    sigma: Annotated[float, Field(gt=0, allow_inf_nan=False, description="the true noise scale")]
    Q: Matrix | None = Field(default=None, description="the state cost weight (default identity)")
    R: Matrix | None = Field(default=None, description="the action cost weight (default identity)")
    K: Matrix | None = Field(default=None, description="the expert's gain, if known")


class DatasetCreate(Strict):
    name: Annotated[Name, Field(description="a name to show")]
    trajectories: Annotated[list[TrajectoryIn], Field(min_length=1, description="the demonstrations")]
    ground_truth: GroundTruth | None = Field(
        default=None, description="the system they came from, if known (synthetic benchmarks)"
    )


class DatasetOut(BaseModel):
    id: str = Field(description="ds_...")
    name: str = Field(description="as given")
    n: int = Field(description="states per step")
    m: int = Field(description="actions per step")
    trajectory_count: int = Field(description="how many trajectories")
    lengths: list[int] = Field(description="each trajectory's number of actions T")
    has_ground_truth: bool = Field(description="whether the true system was given (synthetic benchmarks)")
    created_at: datetime = Field(description="when it was stored (UTC)")


class Page(BaseModel, Generic[T]):
    items: list[T] = Field(description="this page's objects, in the listing's order")
    next_page_token: str | None = Field(
        default=None, description="pass as page_token for the next page; null on the last page"
    )


class FitCreate(FitSpec, Labels):
    """A fit spec plus where its data is (a stored dataset, or trajectories inline), its queue
    priority and its labels."""

    dataset_id: Annotated[str, Field(max_length=100, pattern=NO_NUL)] | None = Field(
        default=None, description="the stored dataset to fit (or give trajectories)"
    )
    trajectories: Annotated[list[TrajectoryIn], Field(min_length=1)] | None = Field(
        default=None, description="demonstrations inline, stored as a dataset (or give dataset_id)"
    )
    priority: Annotated[int, Field(ge=-100, le=100)] = Field(
        default=0, description="workers take higher priorities first, then the oldest"
    )

    def fit_spec(self) -> FitSpec:
        """The spec part of the body. The body was validated as a FitSpec when it was read (it is
        one), so its spec fields are copied into one, not validated again."""
        return FitSpec.model_construct(**{name: getattr(self, name) for name in FitSpec.model_fields})


class Progress(BaseModel):
    iteration: int = Field(description="iterations run")
    total: int = Field(description="iterations asked for (spec.iterations)")
    phase: str | None = Field(
        default=None,
        description="what a running fit is doing: preparing, training, judging candidates (with its"
        " step, e.g. 'judging candidates: the certificates of 5 gains'); null when it is not running",
    )


class LabelsOut(BaseModel):
    name: str | None = Field(description="its label")
    tags: list[str] = Field(description="its tags, sorted")
    notes: str = Field(description="free text")


class FitOut(LabelsOut):
    """A fit: its spec, labels, state and progress (the result is at /controller)."""

    id: str = Field(description="fit_...")
    state: FitState = Field(description="queued, running, succeeded, failed or cancelled")
    layer: Layer = Field(description="the layer the spec asks for")
    dataset_id: str = Field(description="the demonstrations it fits")
    batch_id: str | None = Field(description="the batch it belongs to, if any")
    progress: Progress = Field(
        description="iterations run of total; on a failed or cancelled fit, how far it got"
    )
    attempts: int = Field(description="workers' claims of it so far; a worker that dies costs one")
    max_attempts: int = Field(description="claims lost to dead workers after which it fails")
    error: str | None = Field(description="why it failed; null otherwise")
    spec: FitSpec = Field(description="the spec as run: every field, defaults filled in")
    created_at: datetime = Field(description="when it was queued (UTC)")
    started_at: datetime | None = Field(description="when its last attempt started")
    finished_at: datetime | None = Field(description="when it ended (UTC)")
    duration_seconds: float | None = Field(description="finished_at - started_at, once finished")


class IdentificationOut(BaseModel):
    """The least-squares model of the training demonstrations and its confidence set: with
    probability `confidence` (under x' = A x + B u + sigma w, w ~ N(0, I)), [A, B] lies in
    {X : (X - [A_hat, B_hat]) D_hat (X - [A_hat, B_hat])^T <= I}."""

    A_hat: list[list[float]] = Field(description="the least-squares A")
    B_hat: list[list[float]] = Field(description="the least-squares B")
    sigma_hat: float = Field(description="the residuals' noise scale")
    D_hat: list[list[float]] = Field(description="the confidence set's matrix, (n + m) x (n + m)")
    D_condition: float | None = Field(description="condition number of D_hat")
    confidence: float = Field(description="the probability of the set")
    samples: int = Field(description="steps x_t -> x_(t+1) used")
    rank: int = Field(description="rank of the regressor [x_t; u_t]; n + m when the data identify [A, B]")
    identifiable: bool = Field(description="whether rank == n + m")


class BaselineOut(BaseModel):
    K: list[list[float]] | None = Field(description="null when the method has no gain for these data")
    action_error: float | None = Field(
        description="the same measure as the controller's action_error, for this gain"
    )


class BaselinesOut(BaseModel):
    behaviour_cloning: BaselineOut = Field(description="K = argmin sum |u - K x|^2 (least squares)")
    identified_lqr: BaselineOut = Field(
        description="the LQR gain of the identified model (A_hat, B_hat, Q, R)"
    )


class BackoffOut(BaseModel):
    """A divergence the fit recovered from by itself."""

    iteration: int = Field(description="the iteration whose held-out loss diverged")
    loss: float = Field(description="that loss (past 10 times the best so far)")
    best_loss: float = Field(description="the best held-out loss before it")
    best_iteration: int = Field(description="where that was: the fit went back there")
    lr: float = Field(description="the learning rate it went on with (half the one before)")


class DataCheckOut(BaseModel):
    found: bool = Field(description="whether the check found the defect")
    message: str = Field(description="what it found, or why not, with the figures")
    conclusive: bool | None = Field(
        default=None, description="whether the data sufficed for a verdict (null: always)"
    )


class SaturationCheckOut(DataCheckOut):
    censored_fraction: float = Field(description="the share of the steps left out of imitation")


class DelayCheckOut(DataCheckOut):
    delay: int = Field(description="the steps the expert appears to act late (0: not late)")


class DataChecksOut(BaseModel):
    """What the checks of the demonstrations found (docs/fitting.md, "Data that lie")."""

    saturated_actions: SaturationCheckOut = Field(description="actions clipped at an actuator's bound")
    delayed_expert: DelayCheckOut = Field(description="an expert that acts on an older state")
    noisy_states: DataCheckOut = Field(description="states recorded with measurement noise")
    action_delay: int = Field(description="the spec's action_delay, applied to the policy's pairs")


class WarningOut(BaseModel):
    code: str = Field(description="a stable code (docs/fitting.md lists them)")
    message: str = Field(description="what happened, with the figures, in words")


class RelativeWidthsOut(BaseModel):
    A: float = Field(description="each entry of A within +- this fraction of the identified one")
    B: float = Field(description="each entry of B within +- this fraction of the identified one")


class EvaluationSetOut(BaseModel):
    """The set every candidate is judged on, in the demonstrations' units:
    {[A, B] : ([A, B] - [A_bar, B_bar]) D ([A, B] - [A_bar, B_bar])^T <= I}."""

    kind: str = Field(description="confidence, relative or ellipsoid (the spec's robustness.set.kind)")
    description: str = Field(description="the set in words")
    A_bar: list[list[float]] = Field(description="the set's centre A, n x n")
    B_bar: list[list[float]] = Field(description="the set's centre B, n x m")
    D: list[list[float]] = Field(description="the set's shape, (n + m) x (n + m)")
    confidence: float | None = Field(description="the confidence kind's probability; null otherwise")
    relative: RelativeWidthsOut | None = Field(description="the relative kind's widths; null otherwise")
    certified_on: str = Field(
        description="where the certificates hold: the set, or (relative) an ellipsoid that contains the box"
    )
    sampled_on: str = Field(description="where the models were drawn: the set, or (relative) the box")


class CostQuantilesOut(BaseModel):
    """Of the stationary cost over the models drawn from the set; null where the models at that
    quantile are not stabilised (the cost is infinite)."""

    p50: float | None = Field(description="the median")
    p90: float | None = Field(description="the 90th percentile")
    max: float | None = Field(description="the largest")


class CandidateOut(BaseModel):
    """One gain judged on the evaluation set. Costs are stationary (average per step) under the
    fit's Q, R and sigma."""

    name: str = Field(
        description="learned, behaviour_cloning, identified_lqr, set_robust, or expert (with ground truth)"
    )
    K: list[list[float]] | None = Field(description="the gain, m x n; null when the data give none")
    action_error: float | None = Field(description="the held-out action error, as the controller's")
    certified_worst_case_cost: float | None = Field(
        description="a bound on the cost for every model of the set; null with certificate_error"
    )
    certificate_error: str | None = Field(description="why there is no certificate; null when there is")
    stable_fraction: float | None = Field(description="the share of the drawn models the gain stabilises")
    cost_quantiles: CostQuantilesOut | None = Field(description="the cost over the drawn models")
    true_cost: float | None = Field(
        description="only with ground truth: the cost on the true nominal model (null if it is unstable)"
    )
    true_stable: bool | None = Field(description="only with ground truth: whether it stabilises the truth")
    note: str | None = Field(description="how the gain was made, where it matters")


class RobustnessOut(BaseModel):
    """Every candidate gain on one set and one sample of it, and the one to deploy (the rule is in
    docs/fitting.md, "Which gain to deploy")."""

    set: EvaluationSetOut = Field(description="the set the candidates are judged on")
    samples: int = Field(description="models drawn from the set, the same for every candidate")
    objective: str = Field(description="what the recommendation weighed: balanced, imitate or guarantee")
    candidates: list[CandidateOut] = Field(description="one per gain")
    recommended: str = Field(description="the name of the candidate to deploy")
    recommendation_reason: str = Field(description="why, in words")
    left_out: list[str] = Field(
        description="candidates left out of the recommendation: made from a model the data checks found"
        " biased"
    )
    largest_certifiable_radius: float | None = Field(
        description="when no gain is certifiable on the whole set: the largest fraction of its radius on"
        " which the set_robust gain is; null otherwise"
    )
    largest_certifiable_confidence: float | None = Field(
        description="the same as a confidence, for a confidence set; null otherwise"
    )


class ControllerOut(BaseModel):
    """The learned gain (u = K x, in the demonstrations' units) and the model it was computed
    from: the iterate with the lowest held-out loss, not necessarily the last."""

    fit_id: str = Field(description="the fit this is the controller of")
    layer: Layer = Field(description="the layer that computed K")
    partial: bool = Field(
        description="true for a cancelled fit's controller: what it had learned when it stopped (the"
        " best iterate on the held-out demonstrations so far)"
    )
    K: list[list[float]] = Field(description="the gain, m x n: u = K x")
    A_bar: list[list[float]] = Field(description="the learned (or known) nominal model's A, n x n")
    B_bar: list[list[float]] = Field(description="the learned (or known) nominal model's B, n x m")
    D: list[list[float]] | None = Field(
        description="the uncertainty set {[A, B] : ([A, B] - [A_bar, B_bar]) D ([A, B] - [A_bar, B_bar])^T"
        " <= I}, (n + m) x (n + m); null when the fit has none"
    )
    sigma: float | None = Field(description="the noise scale: x' = A x + B u + sigma w, w ~ N(0, I)")
    Q: list[list[float]] = Field(description="the state cost weight, n x n")
    R: list[list[float]] = Field(description="the action cost weight, m x m")
    worst_case_cost: float | None = Field(
        description="a certified bound on the stationary (average per step) cost of u = K x on every"
        " model in the fit's own set D: the robust layer's own bound, or for another layer the"
        " certificate of its gain over D; null without D or if the gain has no finite bound. A learned D"
        " is a parameter like A_bar: this is not a guarantee about the system that made the data (see"
        " robustness, over a set fixed by the data or the spec)"
    )
    spectral_radius: float = Field(
        description="the largest |eigenvalue| of A_bar + B_bar K, the nominal closed loop (< 1: stable)"
    )
    validation_cost: float | None = Field(
        description="only with a dataset's ground truth: the summed cost over 50 steps of u = K x on the"
        " true system, averaged over 200 runs, each with a model drawn from the true set, x_0 ~ N(0, I)"
        " and noise sigma w (the same draws for every gain: the paper's Table 2 measure)"
    )
    warnings: list[WarningOut] = Field(
        description="what to know about the gain, each with a stable code: worse than another candidate,"
        " destabilising the identified model, never moved, data that do not identify [A, B], ..."
    )
    robustness: RobustnessOut | None = Field(
        description="every candidate gain judged on the evaluation set, and the recommended one; null for"
        " results stored before it existed"
    )
    action_error: float | None = Field(
        description="sqrt(sum |u - K x|^2 / sum |u|^2) over the held-out demonstrations (see action_error_on)"
    )
    action_error_on: str | None = Field(description="validation, or training when none were held out")
    baselines: BaselinesOut | None = Field(description="two gains to judge the learned one against")
    identification: IdentificationOut | None = Field(
        description="the model and confidence set identified from the training demonstrations"
    )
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
    backoffs: list[BackoffOut] | None = Field(
        description="the divergences the fit went back from, with half the learning rate each time"
    )
    data_checks: DataChecksOut | None = Field(
        description="what the checks of the demonstrations found: clipped actions, a late expert, noisy"
        " states; null for results stored before them"
    )
    best_iteration: int | None = Field(
        description="the iteration whose parameters these are (the lowest held-out loss); null when the"
        " fit ran no iteration"
    )
    steps_shortened: int | None = Field(
        description="iterations whose step the layer could not solve, taken again smaller"
    )
    steps_rejected: int | None = Field(
        description="iterations whose step was given up after max_step_retries: the fit stayed where it was"
    )


class MetricOut(BaseModel):
    iteration: int = Field(description="1, 2, ...: the losses after this many optimiser steps")
    train_loss: float = Field(description="the spec's loss on the training demonstrations")
    validation_loss: float | None = Field(
        description="the same loss on the held-out demonstrations; null when none are held out"
    )
    model_losses: dict[str, float] = Field(
        description="only with ground truth: each learned parameter's distance to the true one"
        " (relative Frobenius norm; absolute when the true one is zero)"
    )


class MetricsOut(BaseModel):
    fit_id: str = Field(description="the fit")
    items: list[MetricOut] = Field(description="one per iteration, in order")


def _sweep_model() -> type[BaseModel]:
    """The fields of a fit a sweep can vary, each a list of the values to try."""
    fixed = {"trajectories", "name", "tags", "notes"}
    fields: dict[str, Any] = {
        name: (
            list[field.annotation] | None,  # type: ignore[name-defined]
            Field(default=None, min_length=1, description=f"values of {name} to try"),
        )
        for name, field in FitCreate.model_fields.items()
        if name not in fixed
    }
    return create_model(
        "Sweep",
        __config__=ConfigDict(extra="forbid"),
        __doc__="Each field a list of values; the batch has one fit per combination, in field order.",
        **fields,
    )


Sweep = _sweep_model()


class BatchCreate(Labels, Strict):
    """Either explicit fits, or one spec and a sweep whose cartesian product gives the fits."""

    fits: Annotated[list[FitCreate], Field(min_length=1)] | None = Field(
        default=None, description="the fits, each a full fit spec (or give spec, and a sweep)"
    )
    spec: FitCreate | None = Field(default=None, description="the spec every fit of the sweep starts from")
    sweep: Sweep | None = Field(  # type: ignore[valid-type]
        default=None, description="the spec fields to vary and their values: one fit per combination"
    )


class BatchCreated(BaseModel):
    id: str = Field(description="bat_...")
    fit_ids: list[str] = Field(description="the batch's fits, in the order of fits or of the sweep's product")


class StateCounts(BaseModel):
    """How many of the batch's fits are in each state."""

    queued: int = Field(description="fits waiting for a worker")
    running: int = Field(description="fits a worker is running")
    succeeded: int = Field(description="fits with a controller")
    failed: int = Field(description="fits that ended with an error")
    cancelled: int = Field(description="fits cancelled (a running one keeps a partial controller)")


class BatchOut(LabelsOut):
    id: str = Field(description="bat_...")
    created_at: datetime = Field(description="when it was submitted (UTC)")
    counts: StateCounts = Field(description="its fits by state")
    fit_count: int = Field(description="fits in the batch (deleted ones no longer count)")


class BatchDetail(BatchOut):
    fits: list[FitOut] = Field(description="its fits, in submission order")


class SummaryRow(BaseModel):
    fit_id: str = Field(description="the fit")
    name: str | None = Field(description="its label")
    state: FitState = Field(description="its state")
    values: dict[str, Any] = Field(description="this fit's value of each swept field")
    K: list[list[float]] | None = Field(description="the gain (null until the fit has a controller)")
    train_loss: float | None = Field(description=ABOUT[Metric.TRAIN_LOSS].description)
    validation_loss: float | None = Field(description=ABOUT[Metric.VALIDATION_LOSS].description)
    worst_case_cost: float | None = Field(description=ABOUT[Metric.WORST_CASE_COST].description)
    validation_cost: float | None = Field(description=ABOUT[Metric.VALIDATION_COST].description)
    spectral_radius: float | None = Field(description=ABOUT[Metric.SPECTRAL_RADIUS].description)
    duration_seconds: float | None = Field(description=ABOUT[Metric.DURATION_SECONDS].description)
    iterations: int = Field(description="iterations run")


class BatchSummary(BaseModel):
    """One row per fit of the batch, the fields its fits differ in, and its best fit."""

    batch_id: str = Field(description="the batch")
    swept: list[str] = Field(description="the spec fields whose values differ between the batch's fits")
    best_by: Metric = Field(description="the metric best_fit_id is lowest in")
    best_fit_id: str | None = Field(description="the fit with the lowest best_by (null: none has it yet)")
    rows: list[SummaryRow] = Field(description="one per fit, in submission order")


class EvaluationCreate(Strict):
    """A gain and a system: one model [A, B], or a nominal model A_bar, B_bar with its uncertainty
    D. With fit_id, what is not given is that fit's: its K, and its model A_bar, B_bar, D (when
    neither A nor B is given), Q, R and sigma."""

    fit_id: Annotated[str, Field(max_length=100, pattern=NO_NUL)] | None = Field(
        default=None, description="evaluate this fit's gain: what is not given is the fit's"
    )
    K: Matrix | None = Field(default=None, description="the gain, m x n (u = K x); default: the fit's")
    A: Matrix | None = Field(default=None, description="one model's A (with B)")
    B: Matrix | None = Field(default=None, description="one model's B (with A)")
    A_bar: Matrix | None = Field(
        default=None, description="a nominal model's A (with B_bar, and D for the certificate)"
    )
    B_bar: Matrix | None = Field(default=None, description="a nominal model's B")
    D: Matrix | None = Field(
        default=None, description="the uncertainty set of A_bar, B_bar: gives the certified worst-case bound"
    )
    Q: Matrix | None = Field(
        default=None, description="the state cost weight (default: the fit's, or identity)"
    )
    R: Matrix | None = Field(
        default=None, description="the action cost weight (default: the fit's, or identity)"
    )
    sigma: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        default=None, description="the noise's scale; default: the fit's, or 1"
    )


class EvaluationResult(BaseModel):
    spectral_radius: float = Field(description="the largest |eigenvalue| of A + B K on the model given")
    stable: bool = Field(description="spectral_radius < 1")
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


class EvaluationOut(EvaluationResult):
    """A stored evaluation: its answer, what it was of, and when."""

    id: str = Field(description="ev_...")
    fit_id: str | None = Field(description="the fit whose gain (and model) it evaluated, if any")
    created_at: datetime = Field(description="when it was made (UTC)")
    request: dict[str, Any] = Field(
        description="the model and gain evaluated, as given or taken from the fit"
    )


# Controller views (app/services/analysis.py)

Pole = Annotated[list[float], Field(min_length=2, max_length=2, description="[real part, imaginary part]")]


class ResponseSeriesOut(BaseModel):
    """One unit experiment of u = K x, run for `horizon` steps without noise: norms per step on
    the fit's model, and their percentiles over the models sampled from the set D."""

    index: int = Field(
        description="the state coordinate i of x_0 = e_i (initial_state), or the input j of the"
        " constant disturbance d = e_j added to u from x_0 = 0 (input_step); from 0"
    )
    nominal: list[float | None] = Field(
        description="|x_t| (Euclidean norm), t = 0..horizon, on the fit's model (A_bar, B_bar);"
        " null where it overflows float64"
    )
    nominal_input: list[float | None] = Field(
        description="|u_t|, t = 0..horizon-1, on the fit's model: |K x_t|, or |K x_t + d| for a step"
    )
    p5: list[float | None] | None = Field(
        description="the 5th percentile of |x_t| over the sampled models, per step (null without D)"
    )
    p50: list[float | None] | None = Field(
        description="the median of |x_t| over the sampled models, per step (null without D)"
    )
    p95: list[float | None] | None = Field(
        description="the 95th percentile of |x_t| over the sampled models, per step (null without"
        " D; null entries where models diverge past float64)"
    )


class ResponsesOut(BaseModel):
    initial_state: list[ResponseSeriesOut] = Field(
        description="one per state coordinate i: the response from x_0 = e_i"
    )
    input_step: list[ResponseSeriesOut] = Field(
        description="one per input j: the response from x_0 = 0 to u_t = K x_t + e_j"
    )


class SpreadOut(BaseModel):
    """The gain on models drawn from the fit's set {[A, B] : (X^T - mu^T)^T D (X^T - mu^T) <= I},
    mu = [A_bar, B_bar] (robustlqr.assessment.sample_models, interior draws, a fixed seed)."""

    samples: int = Field(description="models drawn")
    seed: int = Field(description="the seed of the draws: the same models on every call")
    fraction_stable: float = Field(description="share of the models whose closed loop A + B K is stable")
    spectral_radius_min: float = Field(description="smallest spectral radius of A + B K over the models")
    spectral_radius_median: float = Field(
        description="median spectral radius (the lower middle value for an even count)"
    )
    spectral_radius_max: float = Field(description="largest spectral radius of A + B K over the models")


class ExpertOut(BaseModel):
    """The learned gain beside the expert's, from the dataset's ground truth."""

    K_expert: list[list[float]] = Field(description="the ground truth's gain K* (u = K* x)")
    relative_error: float = Field(description="|K - K*| / |K*| (Frobenius norms; |K - K*| if K* = 0)")
    expert_poles: list[Pole] = Field(
        description="eigenvalues of A* + B* K* on the true nominal model, largest modulus first"
    )
    poles_on_true_model: list[Pole] = Field(
        description="eigenvalues of A* + B* K, the learned gain on the true nominal model"
    )
    spectral_radius_on_true_model: float = Field(description="largest modulus of poles_on_true_model")


class AnalysisOut(BaseModel):
    """How the fit's controller u = K x behaves: on the fit's own model (A_bar, B_bar of its
    result, in the data's units), on models sampled from its set D, and beside the expert."""

    fit_id: str = Field(description="the fit")
    layer: str = Field(description="the layer that produced K")
    partial: bool = Field(description="true for a cancelled fit's controller (its last iteration's)")
    K: list[list[float]] = Field(description="the gain (m x n)")
    poles: list[Pole] = Field(description="eigenvalues of A_bar + B_bar K, largest modulus first")
    spectral_radius: float = Field(description="largest modulus of the poles")
    stable: bool = Field(description="spectral_radius < 1")
    horizon: int = Field(description="steps of each response")
    responses: ResponsesOut = Field(description="unit responses on the fit's model and their spread")
    spread: SpreadOut | None = Field(description="the gain on sampled models; null when the fit has no D")
    expert: ExpertOut | None = Field(
        description="null unless the fit's dataset has ground truth with the expert's gain K"
    )


class Alive(BaseModel):
    status: str = Field(description="ok: the process answers")


class CheckOut(BaseModel):
    ok: bool = Field(description="whether the check passed")
    detail: str = Field(description="what it found: a reason where it failed")


class Ready(BaseModel):
    status: str = Field(description="ready, or not ready (503)")
    checks: dict[str, CheckOut] | None = Field(
        default=None,
        description="database, migrations, workers: only for a caller with a valid key (null otherwise)",
    )
