"""The engine's internal units: states and actions divided by their RMS over the demonstrations.

With s_x and s_u those two numbers and r = s_u / s_x, the internal coordinates x_n = x / s_x,
u_n = u / s_u are an exact change of variables for every piece of the problem:

    A_n = A,  B_n = r B,  K_n = K / r,  sigma_n = sigma / s_x,
    Q_n = Q,  R_n = r^2 R             (the cost divided by s_x^2: K does not change),
    D_n = T^-1 D T^-1,  T = blkdiag(I_n, r I_m)   ([A_n, B_n] = [A, B] T, the set maps onto itself),

so a fit in internal units gives, mapped back, the gain of a fit in the user's units, and data in
units a thousand times larger (states and actions alike) gives the same K. Costs map back
multiplied by s_x^2. Data whose scale float64 cannot square (RMS beyond about 1e154 or below
1e-154, or a ratio r as extreme) is refused with `ScaleError`.
"""

import math
import sys
from dataclasses import dataclass

import torch

from robustlqr.errors import RobustLQRError
from robustlqr.imitation.data import Trajectory


class ScaleError(RobustLQRError, ValueError):
    """The demonstrations are all zero, or so large or small that float64 overflows."""


def _rms(what: str, tensors: list[torch.Tensor]) -> float:
    """sqrt(mean(x^2)) over every entry, computed without overflow (by the largest entry first)."""
    largest = max(float(t.abs().max()) for t in tensors)
    if largest == 0:
        raise ScaleError(f"the demonstrations' {what} are all zero: there is nothing to imitate")
    total = sum(float(((t / largest) ** 2).sum()) for t in tensors)
    count = sum(t.numel() for t in tensors)
    return largest * math.sqrt(total / count)


def _squarable(value: float) -> bool:
    square = value * value
    return math.isfinite(square) and square >= sys.float_info.min


@dataclass(frozen=True)
class Scaling:
    """s_x (`state`) and s_u (`action`): the RMS of the demonstrations' states and actions."""

    state: float
    action: float

    @staticmethod
    def of(trajectories: list[Trajectory]) -> "Scaling":
        state = _rms("states", [t.states for t in trajectories])
        action = _rms("actions", [t.actions for t in trajectories])
        for what, value in (("states", state), ("actions", action), ("actions / states", action / state)):
            if not _squarable(value):
                raise ScaleError(
                    f"the demonstrations' {what} have an RMS of {value:.3g}, which float64 cannot square:"
                    " costs would overflow; give the data in other units (for example SI units)"
                )
        return Scaling(state, action)

    @property
    def ratio(self) -> float:
        return self.action / self.state

    def trajectories(self, trajectories: list[Trajectory]) -> list[Trajectory]:
        return [Trajectory(t.states / self.state, t.actions / self.action) for t in trajectories]

    def _factor(self, name: str) -> float:
        """What a user-unit value of `name` (not D) is multiplied by to give the internal one."""
        r = self.ratio
        return {"A_bar": 1.0, "B_bar": r, "Q": 1.0, "R": r * r, "sigma": 1.0 / self.state, "K": 1.0 / r}[name]

    def to_internal(self, name: str, value: torch.Tensor, n: int) -> torch.Tensor:
        """`value` of parameter `name` (or the gain "K") in internal units; n is the state size."""
        internal = _scale_blocks(value, n, 1.0 / self.ratio) if name == "D" else value * self._factor(name)
        if not bool(torch.isfinite(internal).all()):
            raise ScaleError(
                f"{name} overflows float64 in the engine's units (the data's states have an RMS of"
                f" {self.state:.3g}, its actions {self.action:.3g})"
            )
        return internal

    def to_user(self, name: str, value: torch.Tensor, n: int) -> torch.Tensor:
        return _scale_blocks(value, n, self.ratio) if name == "D" else value / self._factor(name)

    def cost_to_user(self, cost: float) -> float:
        return cost * self.state**2


def _scale_blocks(D: torch.Tensor, n: int, factor: float) -> torch.Tensor:
    """T D T with T = blkdiag(I_n, factor I): the D of the set after [A, B] -> [A, B / factor]."""
    scale = torch.ones(D.shape[-1], dtype=D.dtype)
    scale[n:] = factor
    return scale[:, None] * D * scale[None, :]
