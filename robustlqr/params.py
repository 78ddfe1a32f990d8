"""Learnable parameters with sound parameterisations, and the module that feeds them to a layer.

- `PositiveDefinite`: S = L L^T with L lower triangular and a positive (exp) diagonal (full), or
  S = diag(exp(v)) (diagonal). Always symmetric positive definite, for any raw values.
- `PositiveScalar`: s = exp(v) > 0.
- `Unconstrained`: a plain matrix (A_bar, B_bar).
- `Known`: a fixed value held as a buffer, so known and learned parameters read the same way.

Each is initialised from a given value and returns it, exactly, before the first step.

`LAYER_FUNCTIONS` maps each layer's name (`Layer`, as a spec names it) to the layer applied to
such parameters' values, so a caller looks a layer up once and then calls it.
"""

from collections.abc import Collection, Mapping
from typing import Literal, Protocol, TypeAlias, cast, get_args

import torch
from torch import nn

from robustlqr import _checks
from robustlqr._checks import ArrayLike
from robustlqr.errors import ArgumentError, ShapeError
from robustlqr.layers import (
    FiniteHorizonSolution,
    LQRSolution,
    RobustLQRSolution,
    dare_lqr,
    finite_horizon_lqr,
    lmi_lqr,
    robust_lqr,
)


class Known(nn.Module):
    value: torch.Tensor  # a buffer

    def __init__(self, value: ArrayLike, name: str = "value") -> None:
        super().__init__()
        self.register_buffer("value", _checks.as_float64(name, value).clone())

    def forward(self) -> torch.Tensor:
        return self.value


class Unconstrained(nn.Module):
    def __init__(self, value: ArrayLike, name: str = "value") -> None:
        super().__init__()
        self.value = nn.Parameter(_checks.as_float64(name, value).clone())

    def forward(self) -> torch.Tensor:
        return self.value


class PositiveScalar(nn.Module):
    def __init__(self, value: ArrayLike, name: str = "value") -> None:
        super().__init__()
        self.log_value = nn.Parameter(_checks.positive_scalar(name, value).log())

    def forward(self) -> torch.Tensor:
        return self.log_value.exp()


class PositiveDefinite(nn.Module):
    """A symmetric positive definite matrix; structure "full" (Cholesky) or "diagonal"."""

    def __init__(self, value: ArrayLike, structure: str = "full", name: str = "value") -> None:
        super().__init__()
        value = _checks.positive_definite(name, value)
        if structure == "diagonal":
            off_diagonal = value - torch.diag_embed(value.diagonal(dim1=-2, dim2=-1))
            if bool((off_diagonal != 0).any()):
                raise ShapeError(f"{name}: a diagonal parameter needs a diagonal initial value", name)
            self.log_diagonal = nn.Parameter(value.diagonal(dim1=-2, dim2=-1).log())
        elif structure == "full":
            L = torch.linalg.cholesky(value)
            self.log_diagonal = nn.Parameter(L.diagonal(dim1=-2, dim2=-1).log())
            self.strict_lower = nn.Parameter(L.tril(-1))
        else:
            raise ArgumentError(f"structure must be 'full' or 'diagonal', got {structure!r}", "structure")
        self.structure = structure

    def forward(self) -> torch.Tensor:
        diagonal = torch.diag_embed(self.log_diagonal.exp())
        if self.structure == "diagonal":
            return diagonal
        L = self.strict_lower.tril(-1) + diagonal
        return L @ L.mT


Layer = Literal["robust", "lmi", "dare", "finite_horizon"]
ParameterName = Literal["A_bar", "B_bar", "D", "sigma", "Q", "R"]
LAYERS, PARAMETER_NAMES = get_args(Layer), get_args(ParameterName)
Solution: TypeAlias = LQRSolution | RobustLQRSolution | FiniteHorizonSolution


class LayerFunction(Protocol):
    """A layer applied to parameter values by name (A_bar, B_bar, Q, R, sigma; D for the robust
    layer). Each takes the options it needs and ignores the others: x0 and horizon (the
    finite-horizon layer's plan), warm_start (a previous solution of the robust layer, for Newton
    to start from)."""

    def __call__(
        self,
        values: Mapping[str, torch.Tensor],
        /,
        *,
        x0: ArrayLike | None = None,
        horizon: int | None = None,
        warm_start: RobustLQRSolution | None = None,
    ) -> Solution: ...


def _dare(v: Mapping[str, torch.Tensor], **_: object) -> LQRSolution:
    return dare_lqr(v["A_bar"], v["B_bar"], v["Q"], v["R"], v["sigma"])


def _lmi(v: Mapping[str, torch.Tensor], **_: object) -> LQRSolution:
    return lmi_lqr(v["A_bar"], v["B_bar"], v["Q"], v["R"], v["sigma"])


def _robust(
    v: Mapping[str, torch.Tensor], *, warm_start: RobustLQRSolution | None = None, **_: object
) -> RobustLQRSolution:
    if "D" not in v:
        raise ArgumentError("the robust layer needs D", "D")
    return robust_lqr(v["A_bar"], v["B_bar"], v["Q"], v["R"], v["D"], v["sigma"], warm_start=warm_start)


def _finite_horizon(
    v: Mapping[str, torch.Tensor], *, x0: ArrayLike | None = None, horizon: int | None = None, **_: object
) -> FiniteHorizonSolution:
    if x0 is None or horizon is None:
        raise ArgumentError("the finite-horizon layer needs x0 and horizon", "horizon")
    return finite_horizon_lqr(v["A_bar"], v["B_bar"], v["Q"], v["R"], x0, horizon)


LAYER_FUNCTIONS: dict[Layer, LayerFunction] = {
    "robust": _robust,
    "lmi": _lmi,
    "dare": _dare,
    "finite_horizon": _finite_horizon,
}


class _Learned(Protocol):
    """How a learned parameter is made from its initial value."""

    def __call__(self, value: ArrayLike, name: str) -> nn.Module: ...


class LQRParameters(nn.Module):
    """The parameters of an LQR layer, each known (fixed) or learned.

    `learn` names the learned ones among A_bar, B_bar, Q, R, D, sigma; the rest are known.
    D (needed by the robust layer only) is "diagonal" or "full" by `D_structure`.
    Calling the module solves `layer` on the current values.
    """

    def __init__(
        self,
        A_bar: ArrayLike,
        B_bar: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        D: ArrayLike | None = None,
        sigma: ArrayLike = 1.0,
        learn: Collection[str] = (),
        D_structure: str = "diagonal",
    ) -> None:
        super().__init__()
        unknown = set(learn) - set(PARAMETER_NAMES)
        if unknown:
            raise ArgumentError(f"unknown parameters to learn: {sorted(unknown)}", "learn")
        if D is None and "D" in learn:
            raise ArgumentError("D is learned but has no initial value", "D")
        initial = {"A_bar": A_bar, "B_bar": B_bar, "Q": Q, "R": R, "D": D, "sigma": sigma}
        learned: dict[str, _Learned] = {
            "A_bar": Unconstrained,
            "B_bar": Unconstrained,
            "Q": lambda value, name: PositiveDefinite(value, "full", name),
            "R": lambda value, name: PositiveDefinite(value, "full", name),
            "D": lambda value, name: PositiveDefinite(value, D_structure, name),
            "sigma": PositiveScalar,
        }
        self.parameters_by_name = nn.ModuleDict(
            {
                name: learned[name](value, name=name) if name in learn else Known(value, name=name)
                for name, value in initial.items()
                if value is not None
            }
        )
        self.learn = frozenset(learn)

    def values(self) -> dict[str, torch.Tensor]:
        return {name: parameter() for name, parameter in self.parameters_by_name.items()}

    def forward(
        self,
        layer: str,
        x0: ArrayLike | None = None,
        horizon: int | None = None,
        warm_start: RobustLQRSolution | None = None,
    ) -> Solution:
        """The layer's solution at the current values (`LAYER_FUNCTIONS`); `warm_start` (robust
        layer only): a previous `RobustLQRSolution` for Newton to start from."""
        if layer not in LAYERS:
            raise ArgumentError(f"layer must be one of {LAYERS}, got {layer!r}", "layer")
        solve = LAYER_FUNCTIONS[cast(Layer, layer)]
        return solve(self.values(), x0=x0, horizon=horizon, warm_start=warm_start)
