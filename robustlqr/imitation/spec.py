"""What a fit is asked to do: the spec, validated and serialisable (pydantic v2).

The same model is what the service stores and the engine consumes. `FitSpec` checks what it can
alone (names, ranges, finite numbers, a parameter never both known and learned);
`FitSpec.check_dimensions(n, m)` checks what needs the data (shapes, definiteness, what the layer
needs), and raises `SpecError` naming the field.
"""

import math
from typing import Annotated, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from robustlqr import _checks
from robustlqr.errors import RobustLQRError

Layer = Literal["robust", "lmi", "dare", "finite_horizon"]
Loss = Literal["trajectory", "action"]
ParameterName = Literal["A_bar", "B_bar", "D", "sigma", "Q", "R"]
Matrix = list[list[float]]
Value = Matrix | float

MAX_ITERATIONS = 10_000
LAYER_NEEDS = {"robust": {"D", "sigma"}, "lmi": set(), "dare": set(), "finite_horizon": set()}
# Used when a parameter is neither known nor learned: identity costs; for the nominal layers
# sigma only scales the reported cost. (The robust layer needs sigma given.)
DEFAULTS = {"Q": "identity", "R": "identity"}


class SpecError(RobustLQRError, ValueError):
    """A fit spec that cannot be run as given; `field` names the offending entry."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


class OptimizerSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: Literal["rmsprop", "adam", "sgd"] = "rmsprop"
    lr: Annotated[float, Field(gt=0, le=10)] = 0.01
    momentum: Annotated[float, Field(ge=0, lt=1)] = 0.5


class FitSpec(BaseModel):
    """One imitation-learning fit. Defaults follow the paper (RMSprop, lr 0.01, momentum 0.5,
    minibatch 16, 200 iterations)."""

    model_config = ConfigDict(extra="forbid")

    layer: Layer = "robust"
    learn: list[ParameterName] = Field(default_factory=lambda: ["D"])
    known: dict[ParameterName, Value] = Field(default_factory=dict)
    init: dict[ParameterName, Value] = Field(default_factory=dict)
    D_structure: Literal["diagonal", "full"] = "diagonal"
    loss: Loss = "trajectory"
    optimizer: OptimizerSpec = Field(default_factory=OptimizerSpec)
    batch_size: Annotated[int, Field(ge=1, le=4096)] = 16
    iterations: Annotated[int, Field(ge=0, le=MAX_ITERATIONS)] = 200
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0
    validation_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.2
    horizon: Annotated[int, Field(ge=1, le=10_000)] | None = None
    max_step_retries: Annotated[int, Field(ge=0, le=20)] = 5

    @field_validator("learn")
    @classmethod
    def _unique(cls, learn: list[str]) -> list[str]:
        if len(set(learn)) != len(learn):
            raise ValueError("lists a parameter twice")
        return learn

    @field_validator("known", "init")
    @classmethod
    def _finite(cls, values: dict) -> dict:
        for name, value in values.items():
            numbers = [value] if isinstance(value, float) else [x for row in value for x in row]
            if not all(math.isfinite(x) for x in numbers):
                raise ValueError(f"{name} contains NaN or infinity")
        return values

    @field_validator("known")
    @classmethod
    def _not_also_learned(cls, known: dict, info: ValidationInfo) -> dict:
        both = sorted(set(info.data.get("learn", [])) & set(known))
        if both:
            raise ValueError(f"{', '.join(both)} both known and learned")
        return known

    @field_validator("init")
    @classmethod
    def _only_for_learned(cls, init: dict, info: ValidationInfo) -> dict:
        stray = sorted(set(init) - set(info.data.get("learn", [])))
        if stray:
            raise ValueError(f"init given for {', '.join(stray)}, which is not learned")
        return init

    def check_dimensions(self, n: int, m: int) -> dict[str, torch.Tensor]:
        """Check the given values against the data's n and m and the layer's needs; returns
        them (known and init) as checked float64 tensors."""
        expected = {"A_bar": (n, n), "B_bar": (n, m), "Q": (n, n), "R": (m, m), "D": (n + m, n + m)}
        needed = {"A_bar", "B_bar", "Q", "R"} | LAYER_NEEDS[self.layer]
        for name in sorted(needed - set(self.known) - set(self.learn) - set(DEFAULTS)):
            raise SpecError("known", f"the {self.layer} layer needs {name}: give it in known or learn it")
        values = {}
        for group, given in (("known", self.known), ("init", self.init)):
            for name, value in given.items():
                field = f"{group}.{name}"
                try:
                    if name == "sigma":
                        values[name] = _checks.positive_scalar(name, value)
                        if values[name].ndim != 0:
                            raise SpecError(field, "sigma must be a number")
                    elif name in ("Q", "R", "D"):
                        values[name] = _checks.positive_definite(name, value, expected[name][0])
                    else:
                        values[name] = _checks.matrix(name, value, *expected[name])
                except RobustLQRError as error:
                    raise SpecError(field, str(error)) from None
                if name != "sigma" and values[name].ndim != 2:
                    raise SpecError(field, f"{name} must be one matrix")
        if self.D_structure == "diagonal" and "D" in self.init:
            D = values["D"]
            if bool((D - torch.diag(D.diagonal()) != 0).any()):
                raise SpecError("init.D", "a diagonal D needs a diagonal initial value")
        return values
