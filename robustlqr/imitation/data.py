"""Demonstrations: trajectories of different lengths, checked, split, and batched with masks."""

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import torch

from robustlqr import _checks
from robustlqr._checks import ArrayLike
from robustlqr.errors import ShapeError


@dataclass(frozen=True)
class Trajectory:
    """One demonstration: states (T+1, n) x_0..x_T and actions (T, m) u_0..u_{T-1}; `censored`
    (T,), True at the steps whose action is clipped at an actuator's bound (`detectors`): the
    dynamics hold there, but the expert's own action is unknown."""

    states: torch.Tensor
    actions: torch.Tensor
    censored: torch.Tensor | None = None

    @staticmethod
    def checked(states: ArrayLike, actions: ArrayLike, index: int = 0) -> "Trajectory":
        where = f"trajectories[{index}]"
        states = _checks.matrix(f"{where}.states", states)
        actions = _checks.matrix(f"{where}.actions", actions)
        if states.ndim != 2 or actions.ndim != 2:
            raise ShapeError(f"{where}: states and actions must be 2-d arrays")
        if states.shape[0] != actions.shape[0] + 1:
            raise ShapeError(
                f"{where}: states must have one row more than actions (x_0..x_T and u_0..u_(T-1)),"
                f" got {states.shape[0]} and {actions.shape[0]}"
            )
        return Trajectory(states, actions)

    @property
    def length(self) -> int:
        return self.actions.shape[0]


def check_demonstrations(
    trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]],
) -> tuple[list[Trajectory], int, int]:
    """Trajectories (Trajectory objects or {"states", "actions"} mappings) checked, as float64,
    for shapes that agree with each other; returns them with n and m."""
    checked = [
        dataclasses.replace(Trajectory.checked(t.states, t.actions, i), censored=t.censored)
        if isinstance(t, Trajectory)
        else Trajectory.checked(t["states"], t["actions"], i)
        for i, t in enumerate(trajectories)
    ]
    if not checked:
        raise ShapeError("trajectories: at least one trajectory is needed")
    n, m = checked[0].states.shape[1], checked[0].actions.shape[1]
    for i, t in enumerate(checked):
        if t.states.shape[1] != n or t.actions.shape[1] != m:
            raise ShapeError(
                f"trajectories[{i}]: n = {t.states.shape[1]}, m = {t.actions.shape[1]}, but trajectory 0"
                f" has n = {n}, m = {m}"
            )
    return checked, n, m


def split(
    trajectories: list[Trajectory], validation_fraction: float, seed: int
) -> tuple[list[Trajectory], list[Trajectory]]:
    """(training, validation) by a seeded permutation; at least one training trajectory."""
    order = torch.randperm(len(trajectories), generator=torch.Generator().manual_seed(seed)).tolist()
    validation_count = min(int(round(validation_fraction * len(trajectories))), len(trajectories) - 1)
    validation = [trajectories[i] for i in order[:validation_count]]
    training = [trajectories[i] for i in order[validation_count:]]
    return training, validation


@dataclass(frozen=True)
class TrajectoryBatch:
    """Trajectories padded to the longest: states (B, T+1, n), actions (B, T, m), step_mask
    (B, T), True where step t exists (state x_{t+1} and action u_t), and action_mask, the same
    less the censored actions."""

    states: torch.Tensor
    actions: torch.Tensor
    step_mask: torch.Tensor
    action_mask: torch.Tensor

    @staticmethod
    def of(trajectories: list[Trajectory]) -> "TrajectoryBatch":
        longest = max(t.length for t in trajectories)
        n, m = trajectories[0].states.shape[1], trajectories[0].actions.shape[1]
        states = torch.zeros(len(trajectories), longest + 1, n, dtype=torch.float64)
        actions = torch.zeros(len(trajectories), longest, m, dtype=torch.float64)
        mask = torch.zeros(len(trajectories), longest, dtype=torch.bool)
        action_mask = torch.zeros(len(trajectories), longest, dtype=torch.bool)
        for i, t in enumerate(trajectories):
            states[i, : t.length + 1] = t.states
            actions[i, : t.length] = t.actions
            mask[i, : t.length] = True
            action_mask[i, : t.length] = True if t.censored is None else ~t.censored
        return TrajectoryBatch(states, actions, mask, action_mask)

    def rows(self, chosen: list[int]) -> "TrajectoryBatch":
        """The batch of the chosen trajectories, padded to the longest of them: the same as
        `of` on those trajectories, without padding them again."""
        longest = int(self.step_mask[chosen].sum(1).max())
        return TrajectoryBatch(
            self.states[chosen, : longest + 1],
            self.actions[chosen, :longest],
            self.step_mask[chosen, :longest],
            self.action_mask[chosen, :longest],
        )
