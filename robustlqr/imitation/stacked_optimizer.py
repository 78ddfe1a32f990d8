"""The optimizers of several fits as one (`StackedOptimizer`), for a `Cohort`: their parameters
stacked on a first dimension, each row stepped as torch's optimizer of the spec (`SGD`,
`RMSprop` or `Adam`, with the options a spec can give) steps that fit alone, in the same
operations (torch's single-tensor implementations, which it uses on the CPU; equal to rounding,
as torch's kernels fuse some multiply-adds), at the row's own learning rate and with its own
step count (Adam's bias correction). So fits whose optimizers were made at different
iterations (after a back-off) share one.

A row's state converts to and from the state of a torch optimizer of one fit (`row`,
`of_fits`): a fit joins and leaves a cohort with the state it would have had alone. Zeros are
a fresh optimizer's state, exactly: each optimizer's first step from zero moments (and a zero
step count) is the step it takes from none.
"""

from collections.abc import Sequence
from typing import Any

import torch

from robustlqr import F64
from robustlqr.imitation.spec import OptimizerSpec

State = list[dict[str, torch.Tensor]]
"""Per parameter (in the optimizer's order) its entries, each stacked on the rows."""

# torch's defaults for what a spec does not set.
_ADAM_BETAS, _ADAM_EPS = (0.9, 0.999), 1e-8
_RMSPROP_ALPHA, _RMSPROP_EPS = 0.99, 1e-8

_STEP = "step"


def _entries(spec: OptimizerSpec) -> tuple[str, ...]:
    """The names of the optimizer's per-parameter state, as torch's state dicts name them."""
    if spec.name == "adam":
        return (_STEP, "exp_avg", "exp_avg_sq")
    if spec.name == "rmsprop":
        return (_STEP, "square_avg") + (("momentum_buffer",) if spec.momentum > 0 else ())
    return ("momentum_buffer",) if spec.momentum != 0 else ()


class StackedOptimizer:
    """The spec's optimizer over parameters stacked on rows, row `i` at learning rate `lr[i]`."""

    def __init__(self, spec: OptimizerSpec, lr: torch.Tensor, state: State) -> None:
        self.spec, self.lr, self.state = spec, lr, state

    @staticmethod
    def of_fits(
        spec: OptimizerSpec, leaves: Sequence[torch.Tensor], optimizers: Sequence[torch.optim.Optimizer]
    ) -> "StackedOptimizer":
        """The stacked optimizer of fits with their own torch `optimizers` (of the spec, over
        parameters shaped as a row of each of `leaves`), each row in the state of its fit's."""
        names = _entries(spec)
        state: State = []
        for k, leaf in enumerate(leaves):
            own = [_own_state(optimizer, k) for optimizer in optimizers]
            entries = {}
            for name in names:
                if name == _STEP:
                    counts = [float(s[name]) if name in s else 0.0 for s in own]
                    entries[name] = torch.tensor(counts, dtype=F64)
                else:
                    entries[name] = torch.stack(
                        [s[name] if s.get(name) is not None else torch.zeros_like(leaf[0]) for s in own]
                    )
            state.append(entries)
        lr = torch.tensor([optimizer.param_groups[0]["lr"] for optimizer in optimizers], dtype=F64)
        return StackedOptimizer(spec, lr, state)

    def step(self, leaves: Sequence[torch.Tensor]) -> None:
        """One step of each row of `leaves` from its gradient (leaves without one are left, as
        torch leaves them)."""
        with torch.no_grad():
            for leaf, entries in zip(leaves, self.state, strict=True):
                if leaf.grad is not None:
                    getattr(self, f"_{self.spec.name}")(leaf, leaf.grad, entries, _per_row(self.lr, leaf))

    def _adam(
        self, param: torch.Tensor, grad: torch.Tensor, entries: dict[str, torch.Tensor], lr: torch.Tensor
    ) -> None:
        beta1, beta2 = _ADAM_BETAS
        step, exp_avg, exp_avg_sq = entries[_STEP], entries["exp_avg"], entries["exp_avg_sq"]
        step += 1
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        steps = _per_row(step, param)
        step_size = lr / (1 - beta1**steps)
        bias_correction2_sqrt = (1 - beta2**steps) ** 0.5
        denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(_ADAM_EPS)
        param.sub_(step_size * exp_avg / denom)  # torch's addcdiv: (value * t1) / t2

    def _rmsprop(
        self, param: torch.Tensor, grad: torch.Tensor, entries: dict[str, torch.Tensor], lr: torch.Tensor
    ) -> None:
        entries[_STEP] += 1
        square_avg = entries["square_avg"]
        square_avg.mul_(_RMSPROP_ALPHA).addcmul_(grad, grad, value=1 - _RMSPROP_ALPHA)
        avg = square_avg.sqrt().add_(_RMSPROP_EPS)
        if self.spec.momentum > 0:
            buffer = entries["momentum_buffer"]
            buffer.mul_(self.spec.momentum).addcdiv_(grad, avg)
            param.sub_(lr * buffer)
        else:
            param.sub_(lr * grad / avg)

    def _sgd(
        self, param: torch.Tensor, grad: torch.Tensor, entries: dict[str, torch.Tensor], lr: torch.Tensor
    ) -> None:
        if self.spec.momentum != 0:
            buffer = entries["momentum_buffer"]
            buffer.mul_(self.spec.momentum).add_(grad)
            grad = buffer
        param.sub_(lr * grad)

    def restart(self, rows: Sequence[int], lr: Sequence[float]) -> None:
        """The given rows in a fresh optimizer's state, at learning rates `lr`."""
        index = list(rows)
        for entries in self.state:
            for value in entries.values():
                value[index] = 0
        self.lr[index] = torch.tensor(list(lr), dtype=F64)

    def copy(self) -> "StackedOptimizer":
        """A copy that later steps do not change."""
        state = [{name: value.clone() for name, value in entries.items()} for entries in self.state]
        return StackedOptimizer(self.spec, self.lr.clone(), state)

    def rows(self, rows: Sequence[int]) -> "StackedOptimizer":
        """The optimizer of the given rows only, in their order."""
        return StackedOptimizer(self.spec, self.lr[list(rows)], _state_rows(self.state, rows))

    def extended(self, other: "StackedOptimizer") -> "StackedOptimizer":
        """This optimizer's rows, then `other`'s."""
        state = [
            {name: torch.cat([mine[name], theirs[name]]) for name in mine}
            for mine, theirs in zip(self.state, other.state, strict=True)
        ]
        return StackedOptimizer(self.spec, torch.cat([self.lr, other.lr]), state)

    def row(self, i: int, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
        """Row `i`'s state as the state dict of `optimizer`, a fit's own torch optimizer of the
        spec."""
        per_parameter = {
            k: {
                name: torch.tensor(float(value[i])) if name == _STEP else value[i].clone()
                for name, value in entries.items()
            }
            for k, entries in enumerate(self.state)
        }
        groups: list[dict[str, Any]] = optimizer.state_dict()["param_groups"]
        return {"state": per_parameter, "param_groups": groups}


def _own_state(optimizer: torch.optim.Optimizer, k: int) -> dict[str, Any]:
    """The state a fit's torch optimizer keeps for its `k`th parameter (none before its first
    step)."""
    own: dict[str, Any] = optimizer.state.get(optimizer.param_groups[0]["params"][k], {})
    return own


def _per_row(values: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """One value per row, shaped to broadcast over a stacked tensor `like`."""
    return values.reshape(-1, *[1] * (like.ndim - 1))


def _state_rows(state: State, rows: Sequence[int]) -> State:
    index = list(rows)
    return [{name: value[index] for name, value in entries.items()} for entries in state]
