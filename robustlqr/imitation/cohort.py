"""Runs of a group that differ only in values, stepped as one (`Cohort`): each of their
parameters one stacked tensor, one torch optimizer, one loss call; a run leaves its cohort with
its state when it needs its own handling, and runs that agree again form new cohorts
(`cohorts`). `Piece`: the parameters of one or more fits for a layer call made for several.
"""

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import torch

from robustlqr import F64
from robustlqr.errors import RobustLQRError
from robustlqr.imitation.data import TrajectoryBatch
from robustlqr.imitation.losses import action_loss, trajectory_loss
from robustlqr.imitation.outcome import (
    IterationReport,
)
from robustlqr.imitation.run import (
    MAX_BACKOFFS,
    Best,
    FitError,
    Objective,
    Run,
    Step,
    diverged,
    finite_or_inf,
    make_optimizer,
    named_tensors,
    require_finite,
    snapshot,
)
from robustlqr.layers import RobustLQRSolution


@dataclass
class Piece:
    """Parameters of one or more fits for a layer call made for several: their values, stacked
    on a first dimension of `size`, and their warm start (the robust layer's)."""

    values: dict[str, torch.Tensor]
    warm: RobustLQRSolution | None
    size: int

    @staticmethod
    def of(objective: Objective) -> "Piece":
        values = {name: value[None] for name, value in objective.module.values().items()}
        warm = objective.warm_start
        return Piece(values, None if warm is None else RobustLQRSolution.stack([warm]), 1)


Attempted = tuple[torch.Tensor, torch.Tensor] | RobustLQRError | None
"""A run's first attempt at an iteration's step: (gains, loss) with the gradients in place, the
error it met (the run retakes its step alone), or None (not made: the run makes it alone)."""


def form_cohorts(runs: Mapping[int, "Run"]) -> list["Cohort"]:
    """The runs of a group that can be trained as one (`_cohort_key`), as cohorts of two or more."""
    kinds: dict[Hashable, list[int]] = {}
    for i, run in runs.items():
        key = _cohort_key(run) if run.going else None
        if key is not None:
            kinds.setdefault(key, []).append(i)
    return [Cohort({i: runs[i] for i in members}) for members in kinds.values() if len(members) > 1]


def _cohort_key(run: "Run") -> Hashable | None:
    """Runs with the same key can be trained as one `Cohort`: the same `Run.kind` and as many
    optimizer steps taken; None for a run with nothing to learn or a plan."""
    if run.kind is None:
        return None
    return (run.kind, _steps_taken(cast(torch.optim.Optimizer, run.optimizer)))


# The one entry of the optimizers' per-parameter state (SGD, RMSprop, Adam) that is not a tensor
# of the parameter's shape but a count: stacked fits share it, so they must agree on it.
_SHARED_STATE = "step"


def _steps_taken(optimizer: torch.optim.Optimizer) -> float:
    """The optimizer's step count since it was made (0 for SGD, which keeps none)."""
    for per_parameter in optimizer.state.values():
        if _SHARED_STATE in per_parameter:
            return float(per_parameter[_SHARED_STATE])
    return 0.0


def _stacked_batch(batches: Sequence[TrajectoryBatch]) -> TrajectoryBatch:
    """Batches of equal shapes stacked on a new leading dimension, one per fit."""
    return TrajectoryBatch(
        *(
            torch.stack([getattr(b, name) for b in batches])
            for name in ("states", "actions", "step_mask", "action_mask")
        )
    )


def _row_of(state: dict[str, Any], row: int, lr: float) -> dict[str, Any]:
    """One fit's optimizer state, from the state dict of the cohort's optimizer (each state
    tensor stacked as its parameter, the step count shared), at its learning rate `lr`."""
    rows = {
        index: {
            key: snapshot(value) if key == _SHARED_STATE or value is None else value[row].clone()
            for key, value in per_parameter.items()
        }
        for index, per_parameter in state["state"].items()
    }
    return {"state": rows, "param_groups": [group | {"lr": lr} for group in state["param_groups"]]}


def _stacked_state(states: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The state dict of a cohort's optimizer from its fits' own (which agree on the step
    count), at learning rate 1; `_row_of` undoes it."""
    first = states[0]
    stacked = {
        index: {
            key: snapshot(value)
            if key == _SHARED_STATE or value is None
            else torch.stack([s["state"][index][key] for s in states])
            for key, value in per_parameter.items()
        }
        for index, per_parameter in first["state"].items()
    }
    return {"state": stacked, "param_groups": [group | {"lr": 1.0} for group in first["param_groups"]]}


class Cohort:
    """Runs of a group that differ only in values (`_cohort_key`), trained as one from where
    they agree (their start, or a back-off they made at the same iteration): each of their
    parameters stacked into one tensor, one torch optimizer over those at
    learning rate 1 with each fit's step then scaled by its own rate (SGD, RMSprop and Adam
    apply the rate only as the step's final scale), and per iteration one layer call, one
    training-loss and one selection-loss call. A run that needs its own handling (an attempt
    that failed, a divergence to back off from) or that has ended leaves the cohort with its
    state (parameters, optimizer state, previous step, best iterate, warm start) as it would be
    had it trained alone, and goes on as the group's other runs do."""

    def __init__(self, runs: dict[int, "Run"]) -> None:
        self.indices, self.runs = list(runs), list(runs.values())
        first = self.runs[0]
        self.structure, self.objective, self.spec = first.module, first.objective, first.spec
        each = [named_tensors(run.module) for run in self.runs]
        stacked = {name: torch.stack([e[name].detach() for e in each]) for name in each[0]}
        self.names = [name for name, _ in first.module.named_parameters()]
        for name in self.names:
            stacked[name].requires_grad_()
        self.tensors = stacked
        self.optimizer = make_optimizer(self.spec, self._leaves(), 1.0)
        if any(cast(torch.optim.Optimizer, run.optimizer).state for run in self.runs):
            own = [cast(torch.optim.Optimizer, run.optimizer).state_dict() for run in self.runs]
            self.optimizer.load_state_dict(_stacked_state(own))
        self.lr = torch.tensor([run.lr for run in self.runs], dtype=F64)
        self.training = _stacked_batch([run.training_batch for run in self.runs])
        self.selection = _stacked_batch([run.selection_batch for run in self.runs])
        self.warm = RobustLQRSolution.stack([run.objective.warm_start for run in self.runs])
        # The stacked tensors' before the cohort's last step; until its first, each run's own.
        self.previous: Step | None = None
        self.best: list[Best | None] = [run.best for run in self.runs]

    def _leaves(self) -> list[torch.Tensor]:
        return [self.tensors[name] for name in self.names]

    def begin(self) -> Piece:
        """This iteration's minibatches drawn, and the stacked parameters for the layer call."""
        self.chosen = [
            torch.randperm(len(run.training), generator=run.sampler)[: run.spec.batch_size]
            for run in self.runs
        ]
        for leaf in self._leaves():
            leaf.grad = None
        self.values = self._values()
        return Piece(self.values, self.warm, len(self.runs))

    def fail(self) -> list[tuple[int, "Run", Attempted]]:
        """The layer call failed: every run leaves, to make its first attempt alone."""
        return self._leave(dict.fromkeys(range(len(self.runs))), self.chosen)

    def losses(self, gains: torch.Tensor, solution: RobustLQRSolution | None) -> torch.Tensor:
        """Each run's training loss on its minibatch at `gains` (the layer's at the stacked
        parameters; `solution`, the robust layer's, the next call's warm start)."""
        if solution is not None:
            self.warm = solution
        self.gains = gains
        rows = torch.arange(len(self.runs))[:, None]
        picked = torch.stack(self.chosen)
        t = self.training
        minibatch = TrajectoryBatch(
            t.states[rows, picked],
            t.actions[rows, picked],
            t.step_mask[rows, picked],
            t.action_mask[rows, picked],
        )
        self.trained = self._losses(self.values, gains, minibatch)
        return self.trained

    def end(self) -> list[tuple[int, "Run", Attempted]]:
        """After the backward pass: each run's iteration ended (judged, reported, stepped), but
        those of the runs that leave now (their attempt failed, or they diverged and back off),
        returned with their attempt for the group to end the iteration with; runs that have
        ended leave after."""
        gains, losses, values = self.gains, self.trained, self.values
        with torch.no_grad():
            selection = [finite_or_inf(x) for x in self._losses(values, gains, self.selection).tolist()]
        leaving = self._failures(losses)
        for i, run in enumerate(self.runs):
            best = self.best[i]
            if i not in leaving and best is not None and diverged(selection[i], best.loss):
                if len(run.backoffs) < MAX_BACKOFFS:  # its end_iteration backs off
                    leaving[i] = (gains[i], losses[i])
        left = self._leave(leaving, self.chosen) if leaving else []
        if leaving:
            kept = [i for i in range(len(selection)) if i not in leaving]
            gains, losses = gains[kept], losses[kept]
            values = {name: value[kept] for name, value in values.items()}
            selection = [selection[i] for i in kept]
        if self.runs:
            self._end_iteration(gains, losses.tolist(), values, selection)
        ended = [i for i, run in enumerate(self.runs) if not run.going]
        if ended:
            self._leave(dict.fromkeys(ended), chosen=None)
        return left

    def _values(self) -> dict[str, torch.Tensor]:
        """The stacked parameters' values, by the modules' own parametrisations."""
        values = {}
        for name, parameter in self.structure.parameters_by_name.items():
            prefix = f"parameters_by_name.{name}."
            own = {key[len(prefix) :]: t for key, t in self.tensors.items() if key.startswith(prefix)}
            values[name] = torch.func.functional_call(parameter, own, ())
        return values

    def _losses(
        self, values: dict[str, torch.Tensor], gains: torch.Tensor, batch: TrajectoryBatch
    ) -> torch.Tensor:
        if self.spec.loss == "action":
            return action_loss(gains, batch)
        return trajectory_loss(values["A_bar"], values["B_bar"], gains, batch)

    def _failures(self, losses: torch.Tensor) -> dict[int, Attempted]:
        """The rows whose loss or gradient is not finite, with the error each run would meet."""
        finite = torch.isfinite(losses)
        for leaf in self._leaves():
            if leaf.grad is not None:
                finite &= torch.isfinite(leaf.grad).flatten(1).all(1)
        failures: dict[int, Attempted] = {}
        for i in torch.nonzero(~finite)[:, 0].tolist():
            try:
                require_finite(losses[i], "training loss")
                for leaf in self._leaves():
                    if leaf.grad is not None:
                        require_finite(leaf.grad[i], "gradient")
            except FitError as error:
                failures[i] = error
        return failures

    def _end_iteration(
        self,
        gains: torch.Tensor,
        trained: list[float],
        values: dict[str, torch.Tensor],
        selection: list[float],
    ) -> None:
        """`Run.end_iteration` for every run left in the cohort (none of which backs off)."""
        bounds = self.warm.cost.tolist() if self.warm is not None else [None] * len(self.runs)
        moving = self.runs[0].model_losses.moving_distances(gains, values)
        reports = []
        for i, run in enumerate(self.runs):
            K = gains[i]
            report = IterationReport(
                iteration=run.iteration + 1,
                total=run.iterations,
                train_loss=trained[i],
                validation_loss=selection[i] if run.held_out else None,
                model_losses=run.model_losses.with_fixed(moving[i]),
            )
            run.history.append(report)
            reports.append(report)
            best = self.best[i]
            if best is None or selection[i] < best.loss:
                state = [leaf[i].detach().clone() for leaf in self._leaves()]
                self.best[i] = Best(selection[i], run.iteration + 1, state, K.detach().clone(), bounds[i])
        before = [leaf.detach().clone() for leaf in self._leaves()]
        self.previous = Step(
            before,
            snapshot(self.optimizer.state_dict()),
            [None if leaf.grad is None else leaf.grad.clone() for leaf in self._leaves()],
            self.warm,
        )
        self.optimizer.step()
        with torch.no_grad():
            for leaf, old in zip(self._leaves(), before, strict=True):
                leaf.copy_(old + self.lr.reshape(-1, *[1] * (leaf.ndim - 1)) * (leaf - old))
        for run, report in zip(self.runs, reports, strict=True):
            run.iteration += 1
            if run.callback is not None and run.callback(report):
                run.stopped = True

    def _leave(
        self, leaving: Mapping[int, Attempted], chosen: list[torch.Tensor] | None
    ) -> list[tuple[int, "Run", Attempted]]:
        """The rows `leaving` out of the cohort, each run given its state (and, `chosen`, this
        iteration's minibatch); the rest kept."""
        state = self.optimizer.state_dict()
        left = []
        for i, step in leaving.items():
            run = self.runs[i]
            with torch.no_grad():
                for parameter, leaf in zip(run.parameters, self._leaves(), strict=True):
                    parameter.copy_(leaf[i])
            if (p := self.previous) is not None:  # else its optimizer and previous step are its own still
                run.optimizer = make_optimizer(run.spec, run.parameters, run.lr)
                run.optimizer.load_state_dict(_row_of(state, i, run.lr))
                run.previous = Step(
                    [v[i].clone() for v in p.values],
                    _row_of(p.optimizer_state, i, run.lr),
                    [None if g is None else g[i].clone() for g in p.gradients],
                    None if p.solution is None else p.solution.part(i),
                )
            run.best = self.best[i]
            run.objective.warm_start = None if self.warm is None else self.warm.part(i)
            if chosen is not None:
                run.batch = run.training_batch.rows(chosen[i].tolist())
            left.append((self.indices[i], run, step))
        self._keep([i for i in range(len(self.runs)) if i not in leaving])
        return left

    def _keep(self, kept: list[int]) -> None:
        """Only the rows `kept` of every stacked tensor and state, gradients and optimizer state
        included."""
        if len(kept) == len(self.runs):
            return
        state = self.optimizer.state_dict()
        tensors = {}
        for name, tensor in self.tensors.items():
            tensors[name] = tensor.detach()[kept]
            if tensor.requires_grad:
                tensors[name].requires_grad_()
                tensors[name].grad = None if tensor.grad is None else tensor.grad[kept]
        self.tensors = tensors
        self.optimizer = make_optimizer(self.spec, self._leaves(), 1.0)
        self.optimizer.load_state_dict(_rows_of(state, kept))
        if self.previous is not None:
            p = self.previous
            self.previous = Step(
                [v[kept] for v in p.values],
                _rows_of(p.optimizer_state, kept),
                [None if g is None else g[kept] for g in p.gradients],
                _solution_rows(p.solution, kept),
            )
        self.warm = _solution_rows(self.warm, kept)
        self.lr = self.lr[kept]
        self.training, self.selection = (
            TrajectoryBatch(
                *(getattr(b, name)[kept] for name in ("states", "actions", "step_mask", "action_mask"))
            )
            for b in (self.training, self.selection)
        )
        self.best = [self.best[i] for i in kept]
        self.runs = [self.runs[i] for i in kept]
        self.indices = [self.indices[i] for i in kept]


def _rows_of(state: dict[str, Any], rows: list[int]) -> dict[str, Any]:
    """A stacked optimizer's state dict with only the given rows of each state tensor."""
    kept = {
        index: {
            key: value if key == _SHARED_STATE or value is None else value[rows]
            for key, value in per_parameter.items()
        }
        for index, per_parameter in state["state"].items()
    }
    return {"state": kept, "param_groups": state["param_groups"]}


def _solution_rows(solution: RobustLQRSolution | None, rows: list[int]) -> RobustLQRSolution | None:
    return None if solution is None or not rows else solution.select(rows)
