"""Runs of a group that differ only in values, stepped as one (`Cohort`): each of their
parameters one stacked tensor, one optimizer (`StackedOptimizer`), one loss call; a run leaves
its cohort with its state when it needs its own handling, and joins it again once it has had it
(`gather`). `Piece`: the parameters of one or more fits for a layer call made for several.
"""

import itertools
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import torch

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
)
from robustlqr.imitation.stacked_optimizer import StackedOptimizer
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


@dataclass
class StackedStep:
    """A cohort's `Step`: what its rows' last step is taken again from, stacked."""

    values: list[torch.Tensor]
    optimizer: StackedOptimizer
    gradients: list[torch.Tensor | None]
    solution: RobustLQRSolution | None


Attempted = tuple[torch.Tensor, torch.Tensor] | RobustLQRError | None
"""A run's first attempt at an iteration's step: (gains, loss) with the gradients in place, the
error it met (the run retakes its step alone), or None (not made: the run makes it alone)."""


def gather(cohorts: list["Cohort"], runs: Mapping[int, "Run"]) -> list["Cohort"]:
    """`cohorts` with the `runs` that are on their own joined to the one of their `Run.kind`, or
    where none is, as a new cohort: a run alone is a cohort of one, so that it steps as it
    would in a group (the same optimizer's arithmetic); runs of no kind stay on their own."""
    kinds: dict[Hashable, list[int]] = {}
    for i, run in runs.items():
        if run.going and run.kind is not None:
            kinds.setdefault(run.kind, []).append(i)
    cohorts = list(cohorts)
    of_kind = {cohort.kind: cohort for cohort in cohorts}
    for kind, members in kinds.items():
        joining = {i: runs[i] for i in members}
        if kind in of_kind:
            of_kind[kind].join(joining)
        else:
            cohorts.append(Cohort(joining))
    return cohorts


_BATCH_FIELDS = ("states", "actions", "step_mask", "action_mask")


def _stacked_batch(batches: Sequence[TrajectoryBatch]) -> TrajectoryBatch:
    """Batches of equal shapes stacked on a new leading dimension, one per fit."""
    return TrajectoryBatch(*(torch.stack([getattr(b, name) for b in batches]) for name in _BATCH_FIELDS))


class Cohort:
    """Runs of a group of one `Run.kind` (they differ only in values), trained as one: each of
    their parameters stacked into one tensor, one optimizer stepping each row at its fit's rate
    and step count, and per iteration one layer call, one training-loss and one selection-loss
    call. A run that needs its own handling (an attempt that failed, a divergence to back off
    from) or that has ended leaves the cohort with its state (parameters, optimizer state,
    previous step, best iterate, warm start) as it would be had it trained alone, and goes on
    as the group's other runs do; a run on its own joins with its state (`join`)."""

    def __init__(self, runs: dict[int, "Run"]) -> None:
        self.indices, self.runs = list(runs), list(runs.values())
        first = self.runs[0]
        self.kind = first.kind
        self.structure, self.objective, self.spec = first.module, first.objective, first.spec
        each = [named_tensors(run.module) for run in self.runs]
        stacked = {name: torch.stack([e[name].detach() for e in each]) for name in each[0]}
        self.names = [name for name, _ in first.module.named_parameters()]
        for name in self.names:
            stacked[name].requires_grad_()
        self.tensors = stacked
        self.optimizer = StackedOptimizer.of_fits(
            self.spec.optimizer,
            self._leaves(),
            [cast(torch.optim.Optimizer, run.optimizer) for run in self.runs],
        )
        self.training = _stacked_batch([run.training_batch for run in self.runs])
        self.selection = _stacked_batch([run.selection_batch for run in self.runs])
        self.warm = RobustLQRSolution.stack([run.objective.warm_start for run in self.runs])
        # The stacked tensors' before the cohort's last step, for the rows it has stepped; the
        # others (runs that joined since) have their own previous step still, by index.
        self.previous: StackedStep | None = None
        self.own_previous: dict[int, Step | None] = {i: run.previous for i, run in runs.items()}
        self.best: list[Best | None] = [run.best for run in self.runs]

    def join(self, runs: dict[int, "Run"]) -> None:
        """The `runs` (of this cohort's kind, on their own) added as rows, each with its state."""
        other = Cohort(runs)
        size = len(self.runs)
        tensors = {}
        for name, tensor in self.tensors.items():
            tensors[name] = torch.cat([tensor.detach(), other.tensors[name].detach()])
            if tensor.requires_grad:
                tensors[name].requires_grad_()
        if self.previous is not None:  # the new rows' are their own: placeholders here
            p = self.previous
            placeholders = other._leaves()
            self.previous = StackedStep(
                [torch.cat([v, new.detach()]) for v, new in zip(p.values, placeholders, strict=True)],
                p.optimizer.extended(other.optimizer),
                [
                    None if g is None else torch.cat([g, torch.zeros_like(new)])
                    for g, new in zip(p.gradients, placeholders, strict=True)
                ],
                RobustLQRSolution.concatenate([p.solution, None], [size, len(runs)])
                if p.solution is not None
                else None,
            )
        self.tensors = tensors
        self.optimizer = self.optimizer.extended(other.optimizer)
        self.training, self.selection = (
            TrajectoryBatch(
                *(torch.cat([getattr(mine, name), getattr(theirs, name)]) for name in _BATCH_FIELDS)
            )
            for mine, theirs in ((self.training, other.training), (self.selection, other.selection))
        )
        self.warm = RobustLQRSolution.concatenate([self.warm, other.warm], [size, len(runs)])
        self.own_previous |= other.own_previous
        self.best += other.best
        self.runs += other.runs
        self.indices += other.indices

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

    def rows(self) -> list[Piece]:
        """This iteration's parameters row by row, each a piece of one (`begin` first)."""
        return [
            Piece(
                {name: value[r : r + 1] for name, value in self.values.items()},
                None if self.warm is None else self.warm.select([r]),
                1,
            )
            for r in range(len(self.runs))
        ]

    def drop(self, failures: Mapping[int, Attempted]) -> tuple[list[tuple[int, "Run", Attempted]], Piece]:
        """The rows whose layer call fails alone (`failures`: row -> its error) leave, to retake
        their step alone; the others stay, with this iteration's minibatches. Returns those that
        left with their attempts, and the piece of the rows kept."""
        chosen = self.chosen
        left = self._leave(failures, chosen)
        if not self.runs:
            return left, Piece({}, None, 0)
        self.chosen = [c for r, c in enumerate(chosen) if r not in failures]
        self.values = self._values()
        return left, Piece(self.values, self.warm, len(self.runs))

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
        """After the backward pass: each run's iteration ended (judged, reported, stepped or
        backed off), but those of the runs whose attempt failed, which leave now, returned with
        their attempt for the group to end the iteration with; runs that have ended leave after."""
        gains, losses, values = self.gains, self.trained, self.values
        with torch.no_grad():
            selection = [finite_or_inf(x) for x in self._losses(values, gains, self.selection).tolist()]
        leaving = self._failures(losses)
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
        self.previous = StackedStep(
            before,
            self.optimizer.copy(),
            [None if leaf.grad is None else leaf.grad.clone() for leaf in self._leaves()],
            self.warm,
        )
        self.own_previous = {}
        self.optimizer.step(self._leaves())
        backing = [
            i
            for i, (run, best) in enumerate(zip(self.runs, self.best, strict=True))
            if best is not None and diverged(selection[i], best.loss) and len(run.backoffs) < MAX_BACKOFFS
        ]
        if backing:
            self._back_off(backing, selection)
        for run, report in zip(self.runs, reports, strict=True):
            run.iteration += 1
            if run.callback is not None and run.callback(report):
                run.stopped = True

    def _back_off(self, rows: list[int], selection: list[float]) -> None:
        """`Run.end_iteration`'s back-off for the given rows (their iterates diverged), in
        place: each back at its best iterate with half its rate, fresh optimizer state, a cold
        start for the layer and no previous step (this iteration's step undone)."""
        with torch.no_grad():
            for i in rows:
                run, best = self.runs[i], cast(Best, self.best[i])
                run.record_backoff(selection[i], best)
                for leaf, value in zip(self._leaves(), best.state, strict=True):
                    leaf[i] = value
                self.own_previous[self.indices[i]] = None
        self.optimizer.restart(rows, [self.runs[i].lr for i in rows])
        self.warm = _started_cold(self.warm, set(rows))

    def _leave(
        self, leaving: Mapping[int, Attempted], chosen: list[torch.Tensor] | None
    ) -> list[tuple[int, "Run", Attempted]]:
        """The rows `leaving` out of the cohort, each run given its state (and, `chosen`, this
        iteration's minibatch); the rest kept."""
        left = []
        for i, step in leaving.items():
            run, index = self.runs[i], self.indices[i]
            with torch.no_grad():
                for parameter, leaf in zip(run.parameters, self._leaves(), strict=True):
                    parameter.copy_(leaf[i])
            run.optimizer = make_optimizer(run.spec, run.parameters, run.lr)
            run.optimizer.load_state_dict(self.optimizer.row(i, run.optimizer))
            if index in self.own_previous:
                run.previous = self.own_previous.pop(index)
            elif (p := self.previous) is not None:
                optimizer = make_optimizer(run.spec, run.parameters, run.lr)
                run.previous = Step(
                    [v[i].clone() for v in p.values],
                    p.optimizer.row(i, optimizer),
                    [None if g is None else g[i].clone() for g in p.gradients],
                    None if p.solution is None else p.solution.part(i),
                )
            run.best = self.best[i]
            run.objective.warm_start = None if self.warm is None else self.warm.part(i)
            if chosen is not None:
                run.batch = run.training_batch.rows(chosen[i].tolist())
            left.append((index, run, step))
        self._keep([i for i in range(len(self.runs)) if i not in leaving])
        return left

    def _keep(self, kept: list[int]) -> None:
        """Only the rows `kept` of every stacked tensor and state, gradients and optimizer state
        included."""
        if len(kept) == len(self.runs):
            return
        tensors = {}
        for name, tensor in self.tensors.items():
            tensors[name] = tensor.detach()[kept]
            if tensor.requires_grad:
                tensors[name].requires_grad_()
                tensors[name].grad = None if tensor.grad is None else tensor.grad[kept]
        self.tensors = tensors
        self.optimizer = self.optimizer.rows(kept)
        if self.previous is not None:
            p = self.previous
            self.previous = StackedStep(
                [v[kept] for v in p.values],
                p.optimizer.rows(kept),
                [None if g is None else g[kept] for g in p.gradients],
                _solution_rows(p.solution, kept),
            )
        self.warm = _solution_rows(self.warm, kept)
        self.training, self.selection = (
            TrajectoryBatch(*(getattr(b, name)[kept] for name in _BATCH_FIELDS))
            for b in (self.training, self.selection)
        )
        self.best = [self.best[i] for i in kept]
        self.runs = [self.runs[i] for i in kept]
        self.indices = [self.indices[i] for i in kept]


def _started_cold(solution: RobustLQRSolution | None, rows: set[int]) -> RobustLQRSolution | None:
    """`solution` as the next call's warm start, but for the given rows, which start cold."""
    if solution is None:
        return None
    pieces: list[RobustLQRSolution | None] = []
    sizes = []
    for cold, segment in itertools.groupby(range(len(solution.regime)), key=lambda i: i in rows):
        kept = list(segment)
        pieces.append(None if cold else solution.select(kept))
        sizes.append(len(kept))
    return RobustLQRSolution.concatenate(pieces, sizes)


def _solution_rows(solution: RobustLQRSolution | None, rows: list[int]) -> RobustLQRSolution | None:
    return None if solution is None or not rows else solution.select(rows)
