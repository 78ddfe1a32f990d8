"""Imitation losses. Both differentiate through the layer via the gains.

`gains` is one gain K (m, n), for the infinite-horizon layers, or (`plan`) the time-varying
gains K_t (H, m, n) of a finite-horizon plan. Both may carry leading dimensions of fits trained
side by side, with a batch of demonstrations each (the batch's tensors with the same leading
dimensions); each fit gets its own loss.
"""

import torch

from robustlqr.imitation.data import TrajectoryBatch


def _gain_at(gains: torch.Tensor, t: int, plan: bool) -> torch.Tensor:
    return gains[..., t, :, :] if plan else gains


def _masked_mean(squared: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the valid (batch, step) entries and the last dimension, per leading index."""
    return (squared.sum(-1) * mask).sum((-2, -1)) / (mask.sum((-2, -1)) * squared.shape[-1])


def trajectory_loss(
    A_bar: torch.Tensor, B_bar: torch.Tensor, gains: torch.Tensor, batch: TrajectoryBatch, plan: bool = False
) -> torch.Tensor:
    """The paper's loss: from each demonstration's x_0, roll u_t = K_t x_t out on the learned
    nominal model (no noise), and take the mean squared error of the states x_1.. and actions
    u_0.. against the demonstration, over its own length (at most a plan's horizon)."""
    steps = batch.actions.shape[-2]
    if plan:
        steps = min(steps, gains.shape[-3])
    x = batch.states[..., 0, :]
    states, actions = [], []
    for t in range(steps):
        u = x @ _gain_at(gains, t, plan).mT
        x = x @ A_bar.mT + u @ B_bar.mT
        actions.append(u)
        states.append(x)
    mask = batch.step_mask[..., :steps]
    error = torch.cat(
        [
            torch.stack(states, -2) - batch.states[..., 1 : steps + 1, :],
            torch.stack(actions, -2) - batch.actions[..., :steps, :],
        ],
        dim=-1,
    )
    return _masked_mean(error**2, mask)


def action_loss(gains: torch.Tensor, batch: TrajectoryBatch, plan: bool = False) -> torch.Tensor:
    """Behaviour cloning: the policy's action on each demonstrated state against the
    demonstrated action, mean squared error, censored actions left out. A plan's policy acts by
    its first gain K_0, as a receding-horizon controller."""
    K = _gain_at(gains, 0, plan)
    predicted = batch.states[..., :-1, :] @ K[..., None, :, :].mT
    return _masked_mean((predicted - batch.actions) ** 2, batch.action_mask)
