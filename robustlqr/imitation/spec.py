"""What a fit is asked to do: the spec, validated and serialisable (pydantic v2).

The same model is what the service stores and the engine consumes. `FitSpec` checks what it can
alone (names, ranges, finite numbers, a parameter never both known and learned);
`FitSpec.check_dimensions(n, m)` checks what needs the data (shapes, definiteness, what the layer
needs), and raises `SpecError` naming the field.
"""

import math
from collections.abc import Mapping
from typing import Annotated, Literal

import torch
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    WithJsonSchema,
    field_validator,
    model_validator,
)
from typing_extensions import TypeAliasType

from robustlqr import _checks
from robustlqr.errors import RobustLQRError
from robustlqr.params import Layer, ParameterName

Loss = Literal["trajectory", "action"]
OptimizerName = Literal["rmsprop", "adam", "sgd"]
DStructure = Literal["diagonal", "full"]
Matrix = list[list[float]]
Value = Matrix | float


def _matrix_schema(description: str) -> dict[str, object]:
    return {
        "type": "array",
        "items": {"type": "array", "items": {"type": "number"}},
        "description": description,
    }


# `known` and `init` as documented: what each parameter's value must be (`check_dimensions`
# checks the shapes against the data's n and m). Validated as the plain mapping it is.
PARAMETER_VALUES_SCHEMA: dict[str, object] = {
    "type": "object",
    "description": "A value for some of the parameters, by name (n states, m inputs).",
    "properties": {
        "A_bar": _matrix_schema("the nominal A, n x n"),
        "B_bar": _matrix_schema("the nominal B, n x m"),
        "D": _matrix_schema(
            "the uncertainty set {[A, B] : ([A, B] - [A_bar, B_bar]) D ([A, B] - [A_bar, B_bar])^T <= I},"
            " (n+m) x (n+m), symmetric positive definite"
        ),
        "sigma": {"type": "number", "exclusiveMinimum": 0, "description": "the noise scale, a number > 0"},
        "Q": _matrix_schema("the state cost, n x n, symmetric positive definite"),
        "R": _matrix_schema("the input cost, m x m, symmetric positive definite"),
    },
    "additionalProperties": False,
}
ParameterValues = TypeAliasType(
    "ParameterValues",
    Annotated[dict[ParameterName, Value], WithJsonSchema(PARAMETER_VALUES_SCHEMA)],
)

MAX_ITERATIONS = 10_000
# What `learn` is when not given: the model, and for the robust layer its uncertainty set, less
# what is known. (sigma is identified from the data, not learned: no gain depends on it.)
LAYER_LEARNS: dict[Layer, tuple[ParameterName, ...]] = {
    "robust": ("A_bar", "B_bar", "D"),
    "lmi": ("A_bar", "B_bar"),
    "dare": ("A_bar", "B_bar"),
    "finite_horizon": ("A_bar", "B_bar"),
}


# What each layer's gain is a function of (sigma only scales costs; D enters the robust layer only).
GAIN_DEPENDS_ON: dict[Layer, set[ParameterName]] = {
    "robust": {"A_bar", "B_bar", "Q", "R", "D"},
    "lmi": {"A_bar", "B_bar", "Q", "R"},
    "dare": {"A_bar", "B_bar", "Q", "R"},
    "finite_horizon": {"A_bar", "B_bar", "Q", "R"},
}


def default_learn(layer: Layer, known: Mapping[ParameterName, Value]) -> list[ParameterName]:
    return [name for name in LAYER_LEARNS[layer] if name not in known]


class SpecError(RobustLQRError, ValueError):
    """A fit spec that cannot be run as given; `field` names the offending entry."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}", field)


class OptimizerSpec(BaseModel):
    """Adam by default: RMSprop (the paper's) has no bias correction, so its first steps are
    about ten times lr, which threw robust fits that start from an identified model far off."""

    # Served back (in a fit's spec) with every field, defaults included: required in responses.
    model_config = ConfigDict(extra="forbid", json_schema_serialization_defaults_required=True)

    name: OptimizerName = Field(default="adam", description="the optimiser: adam, rmsprop or sgd")
    lr: Annotated[float, Field(gt=0, le=10)] = Field(
        default=0.01, description="the learning rate (a step that fails is retaken with half of it)"
    )
    momentum: Annotated[float, Field(ge=0, lt=1)] = Field(
        default=0.5, description="sgd's and rmsprop's momentum; adam ignores it"
    )


Bounded = Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)]


class ConfidenceSet(BaseModel):
    """The data's confidence set: the identified model and D_hat (identify.py) at `confidence`."""

    model_config = ConfigDict(extra="forbid", json_schema_serialization_defaults_required=True)

    kind: Literal["confidence"] = Field(default="confidence", description="confidence")
    confidence: Annotated[float, Field(gt=0, lt=1)] | None = Field(
        default=None, description="the set's probability; null: the spec's confidence"
    )


class RelativeSet(BaseModel):
    """Every entry of A within +-A (a fraction) of the identified A, of B within +-B of the
    identified B. Sampled on that box; certified on an ellipsoid of the D form that contains it."""

    model_config = ConfigDict(extra="forbid", json_schema_serialization_defaults_required=True)

    kind: Literal["relative"] = Field(description="relative")
    A: Bounded = Field(description="the relative half-width of each entry of A, e.g. 0.1 for +-10 %")
    B: Bounded = Field(description="the relative half-width of each entry of B, e.g. 0.2 for +-20 %")


class EllipsoidSet(BaseModel):
    """A set the user gives, in the demonstrations' units:
    {[A, B] : ([A, B] - [A_bar, B_bar]) D ([A, B] - [A_bar, B_bar])^T <= I}."""

    model_config = ConfigDict(extra="forbid", json_schema_serialization_defaults_required=True)

    kind: Literal["ellipsoid"] = Field(description="ellipsoid")
    A_bar: Matrix = Field(description="the set's centre A, n x n")
    B_bar: Matrix = Field(description="the set's centre B, n x m")
    D: Matrix = Field(description="the set's shape, (n+m) x (n+m), symmetric positive definite")

    @field_validator("A_bar", "B_bar", "D")
    @classmethod
    def _finite(cls, value: Matrix) -> Matrix:
        if not all(math.isfinite(x) for row in value for x in row):
            raise ValueError("contains NaN or infinity")
        return value


RobustnessSetSpec = Annotated[ConfidenceSet | RelativeSet | EllipsoidSet, Field(discriminator="kind")]
Objective = Literal["balanced", "imitate", "guarantee"]
MAX_SAMPLES = 5000


class RobustnessSpec(BaseModel):
    """Where the fit's gain and the other candidates are compared (docs/fitting.md), and what
    the recommendation weighs."""

    model_config = ConfigDict(extra="forbid", json_schema_serialization_defaults_required=True)

    set: RobustnessSetSpec = Field(
        default_factory=ConfidenceSet,
        description="the set the certificates and sampled figures are over: confidence (default: the"
        " data's confidence set), relative (entrywise +- fractions of the identified model) or ellipsoid"
        " (given A_bar, B_bar, D)",
    )
    samples: Annotated[int, Field(ge=1, le=MAX_SAMPLES)] = Field(
        default=200, description="models drawn from the set (the same draws for every candidate)"
    )
    objective: Objective = Field(
        default="balanced",
        description="what the recommendation weighs: balanced (stable on every draw, then the held-out"
        " action error, ties to the certificate), imitate (the held-out action error alone) or guarantee"
        " (the lowest certified cost among certified gains)",
    )


class FitSpec(BaseModel):
    """One imitation-learning fit. Every parameter is known (given, fixed), learned (from `init`
    if given), or neither; a learned one without `init` and one that is neither start from the
    model identified from the demonstrations (A_bar, B_bar, sigma, and D its confidence set at
    `confidence`), Q and R from the identity. Minibatch 16 and 200 iterations as in the paper;
    the optimiser is Adam (lr 0.01) and the loss the action loss, which measured better than the
    paper's RMSprop and trajectory loss on textbook systems (`rlqr experiment systems`)."""

    model_config = ConfigDict(extra="forbid", json_schema_serialization_defaults_required=True)

    layer: Layer = Field(
        default="robust",
        description="robust (LMI-Robust-LQR), lmi (LMI-LQR), dare (exact Riccati LQR), finite_horizon",
    )
    learn: list[ParameterName] | None = Field(
        default=None,
        description="the learned parameters; default: A_bar, B_bar (and D for the robust layer), less the"
        " known ones",
    )
    known: ParameterValues = Field(
        default_factory=dict,
        description="fixed values; a parameter neither known nor learned is identified from the data"
        " (A_bar, B_bar, sigma, D) or the identity (Q, R)",
    )
    init: ParameterValues = Field(
        default_factory=dict,
        description="initial values of learned parameters; default: the identified model and confidence set",
    )
    D_structure: DStructure = Field(
        default="full",
        description="how a learned D is parameterised: full (L L^T, L lower triangular with a positive"
        " diagonal) or diagonal (a diagonal D; an init.D must then be diagonal)",
    )
    loss: Loss = Field(
        default="action",
        description="action: the gain's actions on the demonstrated states; trajectory: the paper's"
        " rollouts of the learned model against the demonstrations",
    )
    confidence: Annotated[float, Field(gt=0, lt=1)] = Field(
        default=0.95, description="the probability of the identified confidence set D_hat"
    )
    optimizer: OptimizerSpec = Field(
        default_factory=OptimizerSpec, description="the optimiser and its settings"
    )
    batch_size: Annotated[int, Field(ge=1, le=4096)] = Field(
        default=16, description="demonstrations drawn (without replacement) per iteration"
    )
    iterations: Annotated[int, Field(ge=0, le=MAX_ITERATIONS)] = Field(
        default=200,
        description="optimiser steps; 0 evaluates the starting parameters. The result is the iterate"
        " with the lowest validation loss (training loss without validation data)",
    )
    seed: Annotated[int, Field(ge=0, lt=2**63)] = Field(
        default=0,
        description="seeds the validation split and the minibatches: the same spec, data and seed give"
        " the same result",
    )
    validation_fraction: Annotated[float, Field(ge=0, lt=1)] = Field(
        default=0.2,
        description="the share of the demonstrations held out for validation (rounded; at least one is"
        " kept for training)",
    )
    horizon: Annotated[int, Field(ge=1, le=10_000)] | None = Field(
        default=None,
        description="the finite_horizon layer's plan length in steps; null: the longest demonstration's"
        " length. Other layers ignore it",
    )
    action_delay: Annotated[int, Field(ge=0, le=100)] = Field(
        default=0,
        description="steps the expert acts late: the policy imitates u_(t+k) = K x_t (the model is still"
        " identified from x_(t+1) = A x_t + B u_t); needs the action loss",
    )
    robustness: RobustnessSpec = Field(
        default_factory=RobustnessSpec,
        description="the set the candidate gains are compared on, the draws, and the recommendation's"
        " objective",
    )
    max_step_retries: Annotated[int, Field(ge=0, le=20)] = Field(
        default=5,
        description="how often a step that makes the layer fail (an infeasible program, a non-finite"
        " loss) is retaken from the previous parameters with half the learning rate before it is"
        " skipped",
    )

    @field_validator("learn")
    @classmethod
    def _unique(cls, learn: list[ParameterName] | None) -> list[ParameterName] | None:
        if learn is not None and len(set(learn)) != len(learn):
            raise ValueError("lists a parameter twice")
        return learn

    @field_validator("known", "init")
    @classmethod
    def _finite(cls, values: dict[ParameterName, Value]) -> dict[ParameterName, Value]:
        for name, value in values.items():
            numbers = [value] if isinstance(value, float) else [x for row in value for x in row]
            if not all(math.isfinite(x) for x in numbers):
                raise ValueError(f"{name} contains NaN or infinity")
        return values

    @field_validator("known")
    @classmethod
    def _not_also_learned(
        cls, known: dict[ParameterName, Value], info: ValidationInfo
    ) -> dict[ParameterName, Value]:
        both = sorted(set(info.data.get("learn") or []) & set(known))
        if both:
            raise ValueError(f"{', '.join(both)} both known and learned")
        return known

    @field_validator("init")
    @classmethod
    def _only_for_learned(
        cls, init: dict[ParameterName, Value], info: ValidationInfo
    ) -> dict[ParameterName, Value]:
        learn = info.data.get("learn")
        if learn is None:
            learn = default_learn(info.data.get("layer", "robust"), info.data.get("known", {}))
        stray = sorted(set(init) - set(learn))
        if stray:
            raise ValueError(f"init given for {', '.join(stray)}, which is not learned")
        return init

    @model_validator(mode="after")
    def _default_learn(self) -> "FitSpec":
        if self.learn is None:
            self.learn = default_learn(self.layer, self.known)
        return self

    @field_validator("action_delay")
    @classmethod
    def _delay_needs_the_action_loss(cls, action_delay: int, info: ValidationInfo) -> int:
        if action_delay and info.data.get("loss", "action") != "action":
            # The trajectory loss rolls u_t = K x_t out: a late expert's demonstrations are not that.
            raise ValueError("action_delay needs the action loss (loss: action)")
        return action_delay

    def check_dimensions(self, n: int, m: int) -> dict[str, torch.Tensor]:
        """Check the given values against the data's n and m; returns them (known and init) as
        checked float64 tensors."""
        expected = {"A_bar": (n, n), "B_bar": (n, m), "Q": (n, n), "R": (m, m), "D": (n + m, n + m)}
        unused = [name for name in self.learn or () if name not in GAIN_DEPENDS_ON[self.layer]]
        if unused:
            raise SpecError(
                "learn",
                f"the {self.layer} layer's gain does not depend on {', '.join(unused)}, so imitation"
                f" cannot learn it (nor would a result say anything about it); learn some of"
                f" {', '.join(sorted(GAIN_DEPENDS_ON[self.layer]))}",
            )
        values: dict[str, torch.Tensor] = {}
        for group, given in (("known", self.known), ("init", self.init)):
            for name, value in given.items():
                field = f"{group}.{name}"
                try:
                    if name == "sigma":
                        values[name] = _checks.positive_scalar(name, value)
                    elif name in ("Q", "R", "D"):
                        values[name] = _checks.positive_definite(name, value, expected[name][0])
                    else:
                        values[name] = _checks.matrix(name, value, *expected[name])
                except RobustLQRError as error:
                    raise SpecError(field, str(error)) from None
                if name == "sigma" and values[name].ndim != 0:
                    raise SpecError(field, "sigma must be a number")
                if name != "sigma" and values[name].ndim != 2:
                    raise SpecError(field, f"{name} must be one matrix")
                _require_representable(field, value, values[name], definite=name in ("Q", "R", "D"))
        if isinstance(self.robustness.set, EllipsoidSet):
            _check_ellipsoid(self.robustness.set, n, m)
        if self.D_structure == "diagonal" and "D" in self.init:
            D = values["D"]
            if bool((D - torch.diag(D.diagonal()) != 0).any()):
                raise SpecError("init.D", "a diagonal D needs a diagonal initial value")
        return values


MAX_PLANNED_STEPS = 500_000
"""The most iterations x horizon of a finite-horizon fit: each iteration plans `horizon` steps
forward and back, about 0.7 ms a step here (30 iterations of a 10,000-step plan took 210 s and
0.5 GB; at the iteration limit it would have held a worker for some 19 hours): about 6 minutes."""


def check_planned_steps(spec: FitSpec, longest: int) -> None:
    """A finite-horizon fit's planning within MAX_PLANNED_STEPS (its horizon, or the longest
    demonstration's `longest` steps where it has none), or SpecError on `horizon`."""
    if spec.layer != "finite_horizon":
        return
    horizon = spec.horizon or longest
    if spec.iterations * horizon > MAX_PLANNED_STEPS:
        whose = "" if spec.horizon else " (the longest demonstration's, as no horizon is given)"
        raise SpecError(
            "horizon",
            f"iterations x horizon may be at most {MAX_PLANNED_STEPS:,} for the finite_horizon layer (each"
            f" iteration plans every step, about 0.7 ms each); {spec.iterations} iterations of"
            f" {horizon} steps{whose} are {spec.iterations * horizon:,}",
        )


def preparation_key(spec: FitSpec) -> tuple[int, float, float, int]:
    """What a fit's prepared data depend on beside the demonstrations: the split (seed,
    validation fraction), the identification's confidence and what is imitated (action delay).
    Fits trained side by side that agree on it share the data's preparation and the candidates
    made from it."""
    return (spec.seed, spec.validation_fraction, spec.confidence, spec.action_delay)


def _check_ellipsoid(given: EllipsoidSet, n: int, m: int) -> None:
    for name, value in (("A_bar", given.A_bar), ("B_bar", given.B_bar), ("D", given.D)):
        try:
            if name == "D":
                checked = _checks.positive_definite(name, value, n + m)
            else:
                checked = _checks.matrix(name, value, n, n if name == "A_bar" else m)
        except RobustLQRError as error:
            raise SpecError(f"robustness.set.{name}", str(error)) from None
        _require_representable(f"robustness.set.{name}", value, checked, definite=name == "D")


LARGEST_GIVEN = 1e100
"""The largest magnitude a given number may have, and the smallest a definite matrix's
eigenvalue may have relative to 1: the fit computes in units the data set (each variable
divided by its RMS), where numbers near float64's range (1e308) overflow and a matrix whose
eigenvalues span more than it holds is singular; such a spec fails at its first iteration or
its end otherwise."""


def _require_representable(field: str, given: object, value: torch.Tensor, definite: bool) -> None:
    """`given` (checked as `value`) within LARGEST_GIVEN's bounds, or SpecError."""
    largest = float(torch.as_tensor(given, dtype=torch.float64).abs().max())
    if largest > LARGEST_GIVEN:
        raise SpecError(
            field,
            f"numbers up to {LARGEST_GIVEN:.0e} in magnitude are accepted (the fit works in units the data"
            f" set, where larger ones overflow); the largest here is {largest:.3g}",
        )
    if definite and value.ndim == 2:
        smallest = float(torch.linalg.eigvalsh(value)[0])
        if smallest < 1 / LARGEST_GIVEN:
            raise SpecError(
                field,
                f"eigenvalues down to {1 / LARGEST_GIVEN:.0e} are accepted (in the fit's units a smaller one"
                f" is zero); the smallest here is {smallest:.3g}",
            )
