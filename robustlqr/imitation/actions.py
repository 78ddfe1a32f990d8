"""How well a gain reproduces the demonstrated actions, the gain that does it best, and the
(state, action) pairs a policy is fitted to."""

import math

import torch

from robustlqr.imitation.data import Trajectory


def policy_pairs(trajectories: list[Trajectory], delay: int) -> list[Trajectory]:
    """The pairs (x_t, u_{t+delay}) of an expert that acts `delay` steps late, as trajectories
    x_0..x_(T-delay) with actions u_delay..u_(T-1) (censored marks shifted with them); the
    trajectories themselves for delay 0. For the policy only: the dynamics hold between a state
    and the action applied at its step, so identification uses the recorded trajectories."""
    if delay == 0:
        return trajectories
    return [
        Trajectory(
            t.states[: t.length - delay + 1],
            t.actions[delay:],
            None if t.censored is None else t.censored[delay:],
        )
        for t in trajectories
        if t.length > delay
    ]


def _rows(trajectories: list[Trajectory]) -> tuple[torch.Tensor, torch.Tensor]:
    """X (N, n), U (N, m): every step's state and action, censored ones left out."""
    X = torch.cat([t.states[:-1] if t.censored is None else t.states[:-1][~t.censored] for t in trajectories])
    U = torch.cat([t.actions if t.censored is None else t.actions[~t.censored] for t in trajectories])
    return X, U


def action_error(K: torch.Tensor, trajectories: list[Trajectory]) -> float:
    """sqrt(sum |u - K x|^2 / sum |u|^2) over every step whose action is not censored: 0 for the
    gain that made the actions, 1 for K = 0 (+inf for actions all zero that K does not
    reproduce)."""
    X, U = _rows(trajectories)
    error, scale = float((U - X @ K.mT).square().sum()), float(U.square().sum())
    if scale == 0:
        return 0.0 if error == 0 else float("inf")
    return math.sqrt(error / scale)


def behaviour_cloning(trajectories: list[Trajectory]) -> torch.Tensor:
    """argmin_K sum |u - K x|^2 over the steps whose action is not censored (minimum-norm least
    squares)."""
    X, U = _rows(trajectories)
    solution: torch.Tensor = torch.linalg.lstsq(X, U, driver="gelsd").solution
    return solution.mT
