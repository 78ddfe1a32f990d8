"""Imitation losses. Both differentiate through the layer via the gains.

`gains` is either one gain K (m, n), for the infinite-horizon layers, or the time-varying gains
K_t (H, m, n) of a finite-horizon plan.
"""

import torch

from robustlqr.imitation.data import TrajectoryBatch


def _gain_at(gains: torch.Tensor, t: int) -> torch.Tensor:
    return gains if gains.ndim == 2 else gains[t]


def _masked_mean(squared: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the valid (batch, step) entries and the last dimension."""
    return (squared.sum(-1) * mask).sum() / (mask.sum() * squared.shape[-1])


def trajectory_loss(
    A_bar: torch.Tensor, B_bar: torch.Tensor, gains: torch.Tensor, batch: TrajectoryBatch
) -> torch.Tensor:
    """The paper's loss: from each demonstration's x_0, roll u_t = K_t x_t out on the learned
    nominal model (no noise), and take the mean squared error of the states x_1.. and actions
    u_0.. against the demonstration, over its own length (at most a plan's horizon)."""
    steps = batch.actions.shape[1] if gains.ndim == 2 else min(batch.actions.shape[1], gains.shape[0])
    x = batch.states[:, 0]
    states, actions = [], []
    for t in range(steps):
        u = x @ _gain_at(gains, t).mT
        x = x @ A_bar.mT + u @ B_bar.mT
        actions.append(u)
        states.append(x)
    mask = batch.step_mask[:, :steps]
    error = torch.cat(
        [
            torch.stack(states, 1) - batch.states[:, 1 : steps + 1],
            torch.stack(actions, 1) - batch.actions[:, :steps],
        ],
        dim=-1,
    )
    return _masked_mean(error**2, mask)


def action_loss(gains: torch.Tensor, batch: TrajectoryBatch) -> torch.Tensor:
    """Behaviour cloning: the policy's action on each demonstrated state against the
    demonstrated action, mean squared error, censored actions left out. A plan's policy acts by
    its first gain K_0, as a receding-horizon controller."""
    K = _gain_at(gains, 0)
    predicted = batch.states[:, :-1] @ K.mT
    return _masked_mean((predicted - batch.actions) ** 2, batch.action_mask)
