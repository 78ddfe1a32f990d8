"""How well a gain reproduces the demonstrated actions, and the gain that does it best."""

import math

import torch

from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.identify import regression


def action_error(K: torch.Tensor, trajectories: list[Trajectory]) -> float:
    """sqrt(sum |u - K x|^2 / sum |u|^2) over every step: 0 for the gain that made the
    actions, 1 for K = 0 (+inf for actions all zero that K does not reproduce)."""
    Z, _ = regression(trajectories)
    n = K.shape[1]
    X, U = Z[:, :n], Z[:, n:]
    error, scale = float((U - X @ K.mT).square().sum()), float(U.square().sum())
    if scale == 0:
        return 0.0 if error == 0 else float("inf")
    return math.sqrt(error / scale)


def behaviour_cloning(trajectories: list[Trajectory]) -> torch.Tensor:
    """argmin_K sum |u - K x|^2 (minimum-norm least squares)."""
    Z, _ = regression(trajectories)
    n = trajectories[0].states.shape[1]
    solution: torch.Tensor = torch.linalg.lstsq(Z[:, :n], Z[:, n:], driver="gelsd").solution
    return solution.mT
