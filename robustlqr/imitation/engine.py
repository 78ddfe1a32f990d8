"""Fit a controller to demonstrations through a differentiable LQR layer: the loop.

    result = fit(spec, trajectories, ground_truth=None, callback=None)

1. The demonstrations are put in internal units (`scaling`: states and actions divided by their
   RMS, an exact change of coordinates, so the units of the data do not change K).
2. A model is identified from the training demonstrations by least squares (`identify`):
   A_hat, B_hat, sigma_hat and the confidence set D_hat. Every parameter that is not given
   starts there (Q and R: the identity; `starting`). For the robust layer, a D_hat so large that
   no gain is robustly stabilising is shrunk (multiplied by 4 until the program solves) and the
   result says so, with the confidence of the smaller set.
3. Per iteration: the layer (`params.LAYER_FUNCTIONS`, looked up once) turns the current
   parameters into gains, the loss compares them with a minibatch of demonstrations, backward,
   one optimizer step, and a report to the callback (which may stop the fit). A step whose next
   parameters make the layer fail (an infeasible SDP, a non-finite loss) is taken again from the
   previous parameters with half the learning rate, up to `spec.max_step_retries` times; then it
   is rejected: the fit stays at the previous parameters, which the layer solved, with the
   optimizer's momentum reset. So a fit that started never dies of a step, and parameters are
   never left NaN. The fit keeps the iterate with the lowest validation loss (training loss
   without validation data). A validation loss past DIVERGENCE_FACTOR times the best so far is
   divergence: the fit goes back to the best iterate with half the learning rate and fresh
   optimizer state, up to MAX_BACKOFFS times (`Backoff`s, reported).
4. The result (`outcome`) has the gain and parameters in the user's units, the identification,
   every candidate gain judged on the evaluation set with the one to deploy (`candidates`), and
   `warnings` (`fit_warnings`) for a gain that is worse than another candidate, destabilises the
   identified model, never moved, diverged or had not converged.

The same spec, data and seed give the same result.

    results = fit_group(specs, trajectories, ground_truth=None, callbacks=None, on_outcomes=None)

trains several specs on the same demonstrations side by side: step 3's layer call is made once
for all of them (their parameters stacked on the layer's batch dimension), and what depends only
on the data's split is prepared once (`_Shared`); everything else is each fit's own (`_Run`), so
each result is the one `fit` gives for its spec, to rounding.
"""

import contextlib
import functools
import json
import math
from collections.abc import Callable, Hashable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import torch
from torch import nn

from robustlqr import F64
from robustlqr._checks import ArrayLike
from robustlqr.assessment import spectral_radius
from robustlqr.errors import ArgumentError, LinAlgError, RobustLQRError, ShapeError
from robustlqr.imitation.actions import behaviour_cloning, policy_pairs
from robustlqr.imitation.data import Trajectory, TrajectoryBatch, check_demonstrations, split
from robustlqr.imitation.detectors import DataChecks, expert_delay, measurement_noise, saturation
from robustlqr.imitation.evaluation_set import HALVINGS, largest_solvable_radius, robust_solvable
from robustlqr.imitation.expert import UncertainSystem
from robustlqr.imitation.fit_warnings import with_warnings
from robustlqr.imitation.identify import Identification, identify
from robustlqr.imitation.losses import action_loss, trajectory_loss
from robustlqr.imitation.outcome import (
    Backoff,
    FinalState,
    FitOutcome,
    IterationReport,
    Judged,
    judge_together,
)
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import FitSpec, preparation_key
from robustlqr.imitation.starting import starting_values
from robustlqr.layers import RobustLQRSolution, compile_kernels
from robustlqr.params import LAYER_FUNCTIONS, LQRParameters

# A held-out loss this many times its best so far (or not finite) is divergence: back off.
DIVERGENCE_FACTOR = 10.0
DIVERGENCE_FLOOR = 1e-6
MAX_BACKOFFS = 4


class FitError(RobustLQRError):
    """The fit could not go on (the layer failed at the start, or at the last good parameters)."""


Callback = Callable[[IterationReport], bool | None]


@dataclass(frozen=True)
class _Step:
    """What a step is taken again from: the parameters' values before it, the optimizer's state
    and the gradients there, and the layer's solution there (the robust layer's warm start; a
    retaken step starts Newton from the parameters the layer solved, not from a failed try's)."""

    values: list[torch.Tensor]
    optimizer_state: dict[str, Any]
    gradients: list[torch.Tensor | None]
    solution: RobustLQRSolution | None


def _optimizer(spec: FitSpec, parameters: Iterable[torch.Tensor], lr: float) -> torch.optim.Optimizer:
    o = spec.optimizer
    if o.name == "rmsprop":
        return torch.optim.RMSprop(parameters, lr=lr, momentum=o.momentum)
    if o.name == "adam":
        return torch.optim.Adam(parameters, lr=lr)
    return torch.optim.SGD(parameters, lr=lr, momentum=o.momentum)


class _Objective:
    """Gains from the module's current parameters through the spec's layer, and the loss on a
    batch. Every call gives the layer the same options, of which it takes its own: the
    finite-horizon layer plans `horizon` steps from x0 = 0; the robust layer starts from its
    previous solution (parameters move little per step, so Newton needs a few iterations
    instead of a cold start)."""

    def __init__(self, spec: FitSpec, module: LQRParameters, n: int, longest: int):
        self.spec, self.module = spec, module
        self.layer = LAYER_FUNCTIONS[spec.layer]
        self.x0, self.horizon = torch.zeros(n, dtype=F64), spec.horizon or longest
        self.warm_start: RobustLQRSolution | None = None

    def gains(self) -> torch.Tensor:
        solution = self.layer(
            self.module.values(), x0=self.x0, horizon=self.horizon, warm_start=self.warm_start
        )
        if isinstance(solution, RobustLQRSolution):
            self.warm_start = solution
        return solution.K

    def bound(self) -> float | None:
        """The robust layer's bound at the last parameters it solved (None for the others)."""
        return None if self.warm_start is None else float(self.warm_start.cost.detach())

    def loss(self, gains: torch.Tensor, batch: TrajectoryBatch) -> torch.Tensor:
        plan = self.spec.layer == "finite_horizon"
        if self.spec.loss == "action":
            return action_loss(gains, batch, plan)
        v = self.module.values()
        return trajectory_loss(v["A_bar"], v["B_bar"], gains, batch, plan)


@dataclass
class _Piece:
    """Parameters of one or more fits for a layer call made for several: their values, stacked
    on a first dimension of `size`, and their warm start (the robust layer's)."""

    values: dict[str, torch.Tensor]
    warm: RobustLQRSolution | None
    size: int

    @staticmethod
    def of(objective: _Objective) -> "_Piece":
        values = {name: value[None] for name, value in objective.module.values().items()}
        warm = objective.warm_start
        return _Piece(values, None if warm is None else RobustLQRSolution.stack([warm]), 1)


class _ModelLosses:
    """Frobenius distances of A_bar, B_bar, D and K (user units) to the truth, relative to the
    truth's norm (absolute where the truth is zero: a relative distance to zero is infinite);
    nothing without a truth. Known parameters never move, so their distances are computed once."""

    def __init__(self, module: LQRParameters, scaling: Scaling, truth: UncertainSystem | None, n: int):
        self.module, self.scaling, self.n = module, scaling, n
        targets = {} if truth is None else {"A_bar": truth.A_bar, "B_bar": truth.B_bar, "D": truth.D}
        if truth is not None and truth.K is not None:
            targets["K"] = truth.K
        parameters = module.parameters_by_name
        self.targets = {name: (target, float(target.norm())) for name, target in targets.items()}
        self.moving = [name for name in targets if name == "K" or name in module.learn]
        self.fixed = {
            name: float(self._distance(name, parameters[name]()))
            for name in targets
            if name not in self.moving and name in parameters
        }

    def _distance(self, name: str, value: torch.Tensor) -> torch.Tensor:
        """The distance of `value` (..., r, c) to the truth, for each leading index."""
        target, scale = self.targets[name]
        difference = self.scaling.to_user(name, value.detach(), self.n) - target
        distance: torch.Tensor = torch.linalg.matrix_norm(difference)
        return distance / scale if scale > 0 else distance

    def __call__(self, K: torch.Tensor) -> dict[str, float]:
        """The distances at the gain K and the module's values."""
        values = {name: self.module.parameters_by_name[name]()[None] for name in self.moving if name != "K"}
        return self.with_fixed(self.moving_distances(K[None], values)[0])

    def moving_distances(
        self, gains: torch.Tensor, values: Mapping[str, torch.Tensor]
    ) -> list[dict[str, float]]:
        """The distances of what moves, for several fits at once (a cohort's, which share the
        truth and the units): gains (G, m, n) and the learned values stacked the same way."""
        moving = {
            name: self._distance(name, gains if name == "K" else values[name]).tolist()
            for name in self.moving
        }
        return [{name: distances[i] for name, distances in moving.items()} for i in range(len(gains))]

    def with_fixed(self, moving: Mapping[str, float]) -> dict[str, float]:
        """All the distances, in the truth's order: `moving`'s and the known parameters'."""
        every = self.fixed | dict(moving)
        return {name: every[name] for name in self.targets if name in every}


def fit(
    spec: FitSpec,
    trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]],
    ground_truth: UncertainSystem | None = None,
    callback: Callback | None = None,
    threads: int = 1,
) -> FitOutcome:
    """The fit of `spec` to the demonstrations (module docstring). It runs with `threads` torch
    threads (the setting is restored after): the layers' matrices are small, and a second
    thread per process made fits 3 x slower on a 2-core machine (docs/performance.md)."""
    with _torch_threads(threads):
        run = _Run(spec, trajectories, ground_truth, callback)
        run.start()
        while run.going:
            run.begin_iteration()
            gains, loss = run.attempts()
            run.end_iteration(gains, loss)
        return run.outcome()


def fit_group(
    specs: Sequence[FitSpec],
    trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]],
    ground_truth: UncertainSystem | None = None,
    callbacks: Sequence[Callback | None] | None = None,
    threads: int = 1,
    on_outcomes: Callable[[Sequence[tuple[int, FitOutcome | RobustLQRError]]], None] | None = None,
) -> list[FitOutcome | RobustLQRError]:
    """The fits of several specs to the same demonstrations, trained side by side: each
    iteration solves the layer once for all of them, their parameters stacked on its batch
    dimension (`group_key` says which specs can be). Everything else is each fit's own: its
    minibatches, optimizer, retaken and rejected steps, back-offs, best iterate, callback and
    end; so each outcome is the one `fit` gives for that spec alone (to rounding: a batched
    solve's arithmetic is not bit for bit a single one's). A fit that fails gives its error in
    its place; the others go on. `on_outcomes([(i, outcome), ...])` hands over the fits that
    ended, as soon as they have (the others may still be training), those that ended together
    at once."""
    specs = list(specs)
    keys = {group_key(spec) for spec in specs}
    if len(keys) > 1:
        raise ArgumentError(f"fit_group: specs that cannot share a layer call ({len(keys)} kinds)", "specs")
    callbacks = list(callbacks) if callbacks is not None else [None] * len(specs)
    trajectories = list(trajectories)
    outcomes: list[FitOutcome | RobustLQRError | None] = [None] * len(specs)
    shared = _Shared()
    runs: dict[int, _Run] = {}

    just_ended: list[tuple[int, FitOutcome | RobustLQRError]] = []

    def ended(i: int, outcome: FitOutcome | RobustLQRError) -> None:
        outcomes[i] = outcome
        runs.pop(i, None)
        just_ended.append((i, outcome))

    def hand_over() -> None:
        if just_ended and on_outcomes is not None:
            on_outcomes(list(just_ended))
        just_ended.clear()

    with _torch_threads(threads):
        for i, (spec, callback) in enumerate(zip(specs, callbacks, strict=True)):
            try:
                runs[i] = _Run(spec, trajectories, ground_truth, callback, shared)
            except RobustLQRError as error:
                ended(i, error)
        for i, gains in _stacked_starts(runs).items():
            try:
                runs[i].start(gains)
            except RobustLQRError as error:
                ended(i, error)
        cohorts: list[_Cohort] = []
        while True:
            in_cohorts = {i for cohort in cohorts for i in cohort.indices}
            finished = {i: run for i, run in runs.items() if not run.going and i not in in_cohorts}
            for i, outcome in _outcomes(finished, shared).items():
                ended(i, outcome)
            hand_over()
            if not runs:
                break
            # Runs on their own (new, or out of a cohort) stacked where they agree.
            joined = _cohorts({i: run for i, run in runs.items() if i not in in_cohorts})
            cohorts += joined
            in_cohorts |= {i for cohort in joined for i in cohort.indices}
            alone = [(i, run) for i, run in runs.items() if i not in in_cohorts]
            steps = _iteration(cohorts, alone)
            cohorts = [cohort for cohort in cohorts if cohort.runs]
            for i, run, step in steps:
                try:
                    if step is None:  # a stacked call that failed: the run's first attempt, alone
                        step = _attempt_error(run)
                    gains, loss = run.attempts(after=step) if isinstance(step, Exception) else step
                    run.end_iteration(gains, loss)
                except RobustLQRError as error:
                    ended(i, error)
    assert all(outcome is not None for outcome in outcomes)  # every run ended above
    return cast(list[FitOutcome | RobustLQRError], outcomes)


def group_key(spec: FitSpec) -> str:
    """Specs with the same key can be trained side by side on the same demonstrations
    (`fit_group`): the same layer and planning horizon. Everything else may differ (learning
    rates, optimizers, seeds, iterations, losses, what is learned, known or given, D's
    structure): it is each fit's own."""
    return json.dumps({"layer": spec.layer, "horizon": spec.horizon}, sort_keys=True)


@contextlib.contextmanager
def _torch_threads(threads: int) -> Iterator[None]:
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous_threads)


def warm_up() -> None:
    """Load what a process's first fit would, which a worker pays at its start instead, not
    inside a user's fit: torch's first optimizer imports torch._dynamo (2-4 s here), and the
    robust layer's kernel is loaded from numba's cache (compiled, about a minute, where setup
    did not)."""
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    compile_kernels()


_Attempted = tuple[torch.Tensor, torch.Tensor] | RobustLQRError | None
"""A run's first attempt at an iteration's step: (gains, loss) with the gradients in place, the
error it met (the run retakes its step alone), or None (not made: the run makes it alone)."""


def _cohorts(runs: Mapping[int, "_Run"]) -> list["_Cohort"]:
    """The runs of a group that can be trained as one (`_cohort_key`), as cohorts of two or more."""
    kinds: dict[Hashable, list[int]] = {}
    for i, run in runs.items():
        key = _cohort_key(run) if run.going else None
        if key is not None:
            kinds.setdefault(key, []).append(i)
    return [_Cohort({i: runs[i] for i in members}) for members in kinds.values() if len(members) > 1]


def _cohort_key(run: "_Run") -> Hashable | None:
    """Runs with the same key can be trained as one `_Cohort`: the same `_Run.kind` and as many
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


def _named_tensors(module: LQRParameters) -> dict[str, torch.Tensor]:
    """The module's parameters and buffers by name, parameters first (the optimizer's order)."""
    return dict(module.named_parameters()) | dict(module.named_buffers())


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
            key: _snapshot(value) if key == _SHARED_STATE or value is None else value[row].clone()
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
            key: _snapshot(value)
            if key == _SHARED_STATE or value is None
            else torch.stack([s["state"][index][key] for s in states])
            for key, value in per_parameter.items()
        }
        for index, per_parameter in first["state"].items()
    }
    return {"state": stacked, "param_groups": [group | {"lr": 1.0} for group in first["param_groups"]]}


class _Cohort:
    """Runs of a group that differ only in values (`_cohort_key`), trained as one from their
    start: each of their parameters stacked into one tensor, one torch optimizer over those at
    learning rate 1 with each fit's step then scaled by its own rate (SGD, RMSprop and Adam
    apply the rate only as the step's final scale), and per iteration one layer call, one
    training-loss and one selection-loss call. A run that needs its own handling (an attempt
    that failed, a divergence to back off from) or that has ended leaves the cohort with its
    state (parameters, optimizer state, previous step, best iterate, warm start) as it would be
    had it trained alone, and goes on as the group's other runs do."""

    def __init__(self, runs: dict[int, "_Run"]) -> None:
        self.indices, self.runs = list(runs), list(runs.values())
        first = self.runs[0]
        self.structure, self.objective, self.spec = first.module, first.objective, first.spec
        each = [_named_tensors(run.module) for run in self.runs]
        stacked = {name: torch.stack([e[name].detach() for e in each]) for name in each[0]}
        self.names = [name for name, _ in first.module.named_parameters()]
        for name in self.names:
            stacked[name].requires_grad_()
        self.tensors = stacked
        self.optimizer = _optimizer(self.spec, self._leaves(), 1.0)
        if any(cast(torch.optim.Optimizer, run.optimizer).state for run in self.runs):
            own = [cast(torch.optim.Optimizer, run.optimizer).state_dict() for run in self.runs]
            self.optimizer.load_state_dict(_stacked_state(own))
        self.lr = torch.tensor([run.lr for run in self.runs], dtype=F64)
        self.training = _stacked_batch([run.training_batch for run in self.runs])
        self.selection = _stacked_batch([run.selection_batch for run in self.runs])
        self.warm = RobustLQRSolution.stack([run.objective.warm_start for run in self.runs])
        # The stacked tensors' before the cohort's last step; until its first, each run's own.
        self.previous: _Step | None = None
        self.best: list[_Best | None] = [run.best for run in self.runs]

    def _leaves(self) -> list[torch.Tensor]:
        return [self.tensors[name] for name in self.names]

    def begin(self) -> _Piece:
        """This iteration's minibatches drawn, and the stacked parameters for the layer call."""
        self.chosen = [
            torch.randperm(len(run.training), generator=run.sampler)[: run.spec.batch_size]
            for run in self.runs
        ]
        for leaf in self._leaves():
            leaf.grad = None
        self.values = self._values()
        return _Piece(self.values, self.warm, len(self.runs))

    def fail(self) -> list[tuple[int, "_Run", _Attempted]]:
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

    def end(self) -> list[tuple[int, "_Run", _Attempted]]:
        """After the backward pass: each run's iteration ended (judged, reported, stepped), but
        those of the runs that leave now (their attempt failed, or they diverged and back off),
        returned with their attempt for the group to end the iteration with; runs that have
        ended leave after."""
        gains, losses, values = self.gains, self.trained, self.values
        with torch.no_grad():
            selection = [_finite_or_inf(x) for x in self._losses(values, gains, self.selection).tolist()]
        leaving = self._failures(losses)
        for i, run in enumerate(self.runs):
            best = self.best[i]
            if i not in leaving and best is not None and _diverged(selection[i], best.loss):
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

    def _failures(self, losses: torch.Tensor) -> dict[int, _Attempted]:
        """The rows whose loss or gradient is not finite, with the error each run would meet."""
        finite = torch.isfinite(losses)
        for leaf in self._leaves():
            if leaf.grad is not None:
                finite &= torch.isfinite(leaf.grad).flatten(1).all(1)
        failures: dict[int, _Attempted] = {}
        for i in torch.nonzero(~finite)[:, 0].tolist():
            try:
                _require_finite(losses[i], "training loss")
                for leaf in self._leaves():
                    if leaf.grad is not None:
                        _require_finite(leaf.grad[i], "gradient")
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
        """`_Run.end_iteration` for every run left in the cohort (none of which backs off)."""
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
                self.best[i] = _Best(selection[i], run.iteration + 1, state, K.detach().clone(), bounds[i])
        before = [leaf.detach().clone() for leaf in self._leaves()]
        self.previous = _Step(
            before,
            _snapshot(self.optimizer.state_dict()),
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
        self, leaving: Mapping[int, _Attempted], chosen: list[torch.Tensor] | None
    ) -> list[tuple[int, "_Run", _Attempted]]:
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
                run.optimizer = _optimizer(run.spec, run.parameters, run.lr)
                run.optimizer.load_state_dict(_row_of(state, i, run.lr))
                run.previous = _Step(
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
        self.optimizer = _optimizer(self.spec, self._leaves(), 1.0)
        self.optimizer.load_state_dict(_rows_of(state, kept))
        if self.previous is not None:
            p = self.previous
            self.previous = _Step(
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
    return None if solution is None or not rows else RobustLQRSolution.stack([solution.part(i) for i in rows])


def _finite_or_inf(loss: float) -> float:
    """A loss that is not finite as +inf: never a best iterate, and compared as the worst."""
    return loss if math.isfinite(loss) else math.inf


def _solve_together(
    objective: _Objective, pieces: Sequence[_Piece]
) -> list[tuple[torch.Tensor, RobustLQRSolution | None]]:
    """One call of the (common) layer on every piece's parameters, one after another on its
    batch dimension (`objective`: any of theirs); each piece's gains, and its part of the
    solution where it is the robust layer's (the next call's warm start)."""
    shared = set.intersection(*(set(piece.values) for piece in pieces))  # a layer takes only what it needs
    values = {
        name: torch.cat([piece.values[name] for piece in pieces])
        for name in pieces[0].values
        if name in shared
    }
    sizes = [piece.size for piece in pieces]
    warm = RobustLQRSolution.concatenate([piece.warm for piece in pieces], sizes)
    solution = objective.layer(values, x0=objective.x0, horizon=objective.horizon, warm_start=warm)
    parts, start = [], 0
    for size in sizes:
        robust = (
            solution.select(range(start, start + size)) if isinstance(solution, RobustLQRSolution) else None
        )
        parts.append((solution.K[start : start + size], robust))
        start += size
    return parts


def _iteration(
    cohorts: list["_Cohort"], alone: list[tuple[int, "_Run"]]
) -> list[tuple[int, "_Run", _Attempted]]:
    """Every run's first attempt at this iteration's step, from one layer call on all their
    parameters (the cohorts' stacked tensors and the others' values) and one backward pass; the
    cohorts end their runs' iterations themselves. Returns the runs for the group to end the
    iteration of, each with its attempt: the runs on their own and those that left a cohort. A
    layer call that fails does not say for which problem: each run then makes its first attempt
    alone."""
    for _, run in alone:
        run.begin_iteration()
    if len(alone) == 1 and not cohorts:
        i, run = alone[0]
        return [(i, run, _attempt_error(run))]
    pieces = [cohort.begin() for cohort in cohorts] + [_Piece.of(run.objective) for _, run in alone]
    objective = cohorts[0].objective if cohorts else alone[0][1].objective
    try:
        solutions = _solve_together(objective, pieces)
    except (RobustLQRError, LinAlgError):
        return [left for cohort in cohorts for left in cohort.fail()] + [(i, run, None) for i, run in alone]
    total: list[torch.Tensor] = []
    for cohort, (gains, robust) in zip(cohorts, solutions, strict=False):
        total.append(cohort.losses(gains, robust).sum())
    attempts: list[tuple[int, _Run, _Attempted]] = []
    for (i, run), (stacked, robust) in zip(alone, solutions[len(cohorts) :], strict=True):
        if robust is not None:
            run.objective.warm_start = robust.part(0)
        gains = stacked[0]
        try:
            loss = run.objective.loss(gains, run.batch)
            _require_finite(loss, "training loss")
            attempts.append((i, run, (gains, loss)))
            total.append(loss)
        except RobustLQRError as error:
            attempts.append((i, run, error))
    if total:
        cast(torch.Tensor, sum(total)).backward()  # type: ignore[no-untyped-call]  # each fit's own gradients
    for k, (i, run, step) in enumerate(attempts):
        if not isinstance(step, Exception):
            try:
                run.require_finite_gradients()
            except RobustLQRError as error:
                attempts[k] = (i, run, error)
    for cohort in cohorts:
        attempts += cohort.end()
    return attempts


def _stacked_starts(runs: dict[int, "_Run"]) -> dict[int, torch.Tensor | None]:
    """Each run's gains at its starting values from one layer call, or None for each (each
    solves its own) where there is one run or that call fails."""
    if len(runs) > 1:
        try:
            with torch.no_grad():
                objectives = [run.objective for run in runs.values()]
                solutions = _solve_together(objectives[0], [_Piece.of(o) for o in objectives])
            gains: dict[int, torch.Tensor | None] = {}
            for (i, run), (stacked, robust) in zip(runs.items(), solutions, strict=True):
                if robust is not None:
                    run.objective.warm_start = robust.part(0)
                gains[i] = stacked[0]
            return gains
        except (RobustLQRError, LinAlgError):
            pass
    return dict.fromkeys(runs)


def _outcomes(ending: dict[int, "_Run"], shared: "_Shared") -> dict[int, FitOutcome | RobustLQRError]:
    """The outcomes (or errors) of runs that ended together, their learned gains judged stacked
    (`outcome.judge_together`) where they are several."""
    finals = {i: run.final_state() for i, run in ending.items()}
    if len(finals) > 1:
        truth = next(iter(ending.values())).truth
        with contextlib.suppress(RobustLQRError):  # then each judges its own, and meets its own error
            judge_together(list(finals.values()), truth, shared.judged)
    outcomes: dict[int, FitOutcome | RobustLQRError] = {}
    for i, final in finals.items():
        try:
            outcomes[i] = ending[i].outcome(final, shared.judged)
        except RobustLQRError as error:
            outcomes[i] = error
    return outcomes


def _attempt_error(run: "_Run") -> tuple[torch.Tensor, torch.Tensor] | RobustLQRError:
    try:
        return run.attempt()
    except (RobustLQRError, LinAlgError) as error:
        return error if isinstance(error, RobustLQRError) else FitError(str(error))


@dataclass(frozen=True)
class _Data:
    """The demonstrations prepared for a fit: in internal units, split, checked, the model
    identified from the training ones and their behaviour-cloned gain (what the spec's seed,
    validation fraction, confidence and action delay decide)."""

    scaling: Scaling
    training: list[Trajectory]  # the policy's pairs (x_t, u_(t+action_delay)), censored actions marked
    validation: list[Trajectory]
    identification: Identification
    checks: DataChecks
    K_cloned: torch.Tensor
    n: int
    m: int
    longest: int  # the longest demonstration's steps


def _prepared(spec: FitSpec, trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]]) -> _Data:
    trajectories, n, m = check_demonstrations(trajectories)
    scaling = Scaling.of(trajectories)
    internal = scaling.trajectories(trajectories)
    clipped = saturation(internal)
    training, validation = split(clipped.censor(internal), spec.validation_fraction, spec.seed)
    identification = identify(training, spec.confidence)  # the dynamics: the recorded steps
    checks = DataChecks(clipped, expert_delay(training), measurement_noise(training), spec.action_delay)
    delay = spec.action_delay
    training, validation = policy_pairs(training, delay), policy_pairs(validation, delay)
    if not training:
        raise ShapeError(f"action_delay: every training trajectory has at most {delay} steps", "action_delay")
    longest = max(t.length for t in trajectories)
    return _Data(
        scaling, training, validation, identification, checks, behaviour_cloning(training), n, m, longest
    )


@dataclass
class _Shared:
    """What the fits of a group (`fit_group`) compute once and share, each keyed by what it
    depends on beside the demonstrations: the prepared data by `preparation_key`, the shrink
    factor of a set by the starting values, and what the outcomes judge once (`outcome.Judged`)."""

    data: dict[Hashable, _Data] = field(default_factory=dict)
    shrinks: dict[Hashable, float] = field(default_factory=dict)
    judged: Judged = field(default_factory=Judged)


@dataclass(frozen=True)
class _Best:
    """The best iterate so far: its loss on the selection batch, iteration, module state, and the
    gain and robust bound (None for another layer) the layer gave at it."""

    loss: float
    iteration: int
    state: list[torch.Tensor]  # the parameters' values
    K: torch.Tensor
    bound: float | None


class _Run:
    """One fit's training, an iteration at a time: `fit` runs one, `fit_group` several side by
    side. Construction prepares it (units, split, identification, data checks, starting values,
    the robust layer's set); each iteration is `begin_iteration`, `attempts` (or a first
    attempt made in a group), `end_iteration`; `outcome` at the end."""

    def __init__(
        self,
        spec: FitSpec,
        trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]],
        ground_truth: UncertainSystem | None,
        callback: Callback | None,
        shared: "_Shared | None" = None,
    ) -> None:
        """`shared`: what other fits of a group on the same demonstrations computed (the data's
        preparation by split, the shrunk set by starting values), to compute once."""
        key = preparation_key(spec)
        data = shared.data.get(key) if shared is not None else None
        if data is None:
            data = _prepared(spec, trajectories)
            if shared is not None:
                shared.data[key] = data
        scaling, identification, checks = data.scaling, data.identification, data.checks
        training, validation, K_cloned, n = data.training, data.validation, data.K_cloned, data.n
        # The known and initial values as tensors, checked against this data: the library's check for
        # its callers (a fit the service queued was checked against the same n and m when it came in).
        given = spec.check_dimensions(n, data.m)
        start, started_from = starting_values(
            spec, given, identification, K_cloned, validation or training, scaling, n
        )
        assert spec.learn is not None  # FitSpec's validation fills it in
        module = LQRParameters(**start, learn=spec.learn, D_structure=spec.D_structure)
        self.objective = _Objective(spec, module, n, data.longest)
        shrinks = shared.shrinks if shared is not None else None
        shrink = _shrink_until_solvable(module, K_cloned, shrinks) if _D_from_data(spec) else 1.0
        self.K_start: torch.Tensor | None = None  # `start` solves it
        self.bound_start: float | None = None
        self.spec, self.module, self.truth, self.callback = spec, module, ground_truth, callback
        self.model_losses = _ModelLosses(module, scaling, ground_truth, n)
        self.scaling, self.identification = scaling, identification
        self.training, self.validation = training, validation
        validation_batch = TrajectoryBatch.of(validation) if validation else None
        self.held_out = validation_batch is not None
        self.training_batch = TrajectoryBatch.of(training)  # minibatches are rows of it
        self.selection_batch = validation_batch or self.training_batch  # chooses the best iterate
        self.parameters = list(module.parameters())
        self.lr = spec.optimizer.lr
        self.optimizer = _optimizer(spec, self.parameters, self.lr) if self.parameters else None
        self.sampler = torch.Generator().manual_seed(spec.seed + 1)
        self.batch = self.selection_batch
        self.history: list[IterationReport] = []
        self.previous: _Step | None = None  # before the last step
        # (loss on selection_batch, iteration, module state) of the best iterate so far
        self.best: _Best | None = None
        self.stopped = False
        self.shortened = self.rejected = 0
        self.backoffs: list[Backoff] = []
        self.iterations = spec.iterations if self.parameters else 0
        self.iteration = 0
        # What the outcome says of how the fit started (beside the iterations' own record).
        self.K_cloned, self.started_from, self.shrink, self.checks = K_cloned, started_from, shrink, checks

    def start(self, gains: torch.Tensor | None = None) -> None:
        """The gain at the starting values: `gains`, solved with other fits', or solved here."""
        if gains is None:
            with torch.no_grad():
                gains = _first_gain(self.objective)
        self.K_start = _policy_gain(gains)
        self.bound_start = self.objective.bound()

    @property
    def going(self) -> bool:
        return not self.stopped and self.iteration < self.iterations

    @functools.cached_property
    def kind(self) -> Hashable | None:
        """What runs stacked in a `_Cohort` share: the layer (not a plan's, whose gains carry a
        horizon), loss, minibatch size, optimizer but for its learning rate, step retries,
        parameters (which are learned, their shapes) and the data's shapes; None for a run with
        nothing to learn or a plan."""
        spec = self.spec
        if self.optimizer is None or spec.layer == "finite_horizon":
            return None
        tensors = tuple(
            (name, tuple(t.shape), t.requires_grad) for name, t in _named_tensors(self.module).items()
        )
        batches = (
            tuple(self.training_batch.states.shape),
            tuple(self.selection_batch.states.shape),
            self.held_out,
        )
        optimizer = spec.optimizer.model_dump_json(exclude={"lr"})
        return (
            group_key(spec),
            spec.loss,
            spec.batch_size,
            optimizer,
            spec.max_step_retries,
            tensors,
            batches,
        )

    def begin_iteration(self) -> None:
        """Draw this iteration's minibatch."""
        chosen = torch.randperm(len(self.training), generator=self.sampler)[: self.spec.batch_size].tolist()
        self.batch = self.training_batch.rows(chosen)
        assert self.optimizer is not None  # iterations > 0 only with parameters
        self.optimizer.zero_grad()

    def attempt(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The gains and loss at the current parameters, with their gradients."""
        assert self.optimizer is not None
        self.optimizer.zero_grad()
        gains = self.objective.gains()
        loss = self.objective.loss(gains, self.batch)
        _require_finite(loss, "training loss")
        loss.backward()  # type: ignore[no-untyped-call]
        self.require_finite_gradients()
        return gains, loss

    def require_finite_gradients(self) -> None:
        for p in self.parameters:
            if p.grad is not None:
                _require_finite(p.grad, "gradient")

    def attempts(self, after: RobustLQRError | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """This iteration's step: its first attempt, or (`after` the first attempt failed, in a
        group) the next ones. A failing attempt is taken again from the previous parameters with a
        smaller learning rate, `spec.max_step_retries` times; then the step is given up (back to
        the previous parameters, which the layer solved, without momentum) and made once more."""
        failure: Exception | None = after
        attempt = 0
        while True:
            if failure is not None:
                self._recover(failure, attempt)
                attempt += 1
            try:
                return self.attempt()
            except (RobustLQRError, LinAlgError) as error:
                failure = error

    def _recover(self, error: Exception, attempt: int) -> None:
        assert self.optimizer is not None
        if self.previous is None or attempt > self.spec.max_step_retries:
            where = " (at the last parameters the layer solved)" if self.previous else ""
            raise FitError(f"iteration {self.iteration + 1}: {error}{where}") from error
        self.objective.warm_start = self.previous.solution
        if attempt < self.spec.max_step_retries:
            self.shortened += attempt == 0
            factor = 0.5 ** (attempt + 1)
            _retake_previous_step(self.parameters, self.optimizer, self.previous, lr_factor=factor)
        else:  # give the step up: back to the parameters the layer solved, no momentum
            self.rejected += 1
            _restore(self.parameters, self.previous.values)
            self.optimizer = _optimizer(self.spec, self.parameters, self.lr)

    def end_iteration(self, gains: torch.Tensor, loss: torch.Tensor) -> None:
        """Judge the iterate on the selection batch, report it, keep it if it is the best, back off
        if it diverged, else step; the callback may stop the fit."""
        assert self.optimizer is not None
        with torch.no_grad():
            selection_loss = _finite_or_inf(float(self.objective.loss(gains, self.selection_batch)))
        K = _policy_gain(gains)
        report = IterationReport(
            iteration=self.iteration + 1,
            total=self.iterations,
            train_loss=float(loss.detach()),
            validation_loss=selection_loss if self.held_out else None,
            model_losses=self.model_losses(K),
        )
        self.history.append(report)
        best = self.best
        if best is not None and _diverged(selection_loss, best.loss) and len(self.backoffs) < MAX_BACKOFFS:
            # Back to the best iterate with half the learning rate and no momentum, instead of a
            # step from this iterate's gradients.
            self.lr /= 2
            self.backoffs.append(
                Backoff(self.iteration + 1, selection_loss, best.loss, best.iteration, self.lr)
            )
            _restore(self.parameters, best.state)
            self.optimizer = _optimizer(self.spec, self.parameters, self.lr)
            self.objective.warm_start = None  # the parameters are far from the last solution's
            self.previous = None
        else:
            if best is None or selection_loss < best.loss:
                state = _copies(self.parameters)
                bound = self.objective.bound()
                self.best = _Best(selection_loss, self.iteration + 1, state, K.detach().clone(), bound)
            self.previous = _Step(
                _copies(self.parameters),
                _snapshot(self.optimizer.state_dict()),
                [None if p.grad is None else p.grad.clone() for p in self.parameters],
                self.objective.warm_start,
            )
            self.optimizer.step()
        self.iteration += 1
        if self.callback is not None and self.callback(report):
            self.stopped = True

    def final_state(self) -> FinalState:
        """The fit at its end: the best iterate's parameters loaded (its gain as the layer gave it
        then)."""
        assert self.K_start is not None  # started before its first iteration
        if self.best is not None:
            _restore(self.parameters, self.best.state)
            K_final, bound = self.best.K, self.best.bound
        else:
            K_final, bound = self.K_start, self.bound_start
        return FinalState(
            spec=self.spec,
            K=K_final,
            module=self.module,
            scaling=self.scaling,
            identification=self.identification,
            training=self.training,
            validation=self.validation,
            K_cloned=self.K_cloned,
            started_from=self.started_from,
            shrink=self.shrink,
            shortened=self.shortened,
            rejected=self.rejected,
            backoffs=self.backoffs,
            checks=self.checks,
            robust_bound=bound,
        )

    def outcome(self, final: FinalState | None = None, shared: Judged | None = None) -> FitOutcome:
        """The outcome of `final` (this run's `final_state`), with its warnings; `shared`: what
        the outcomes of other fits on the same data judged, to judge once."""
        final = final or self.final_state()
        best_iteration = self.best.iteration if self.best else None
        outcome = final.outcome(
            self.history, self.truth, self.iteration, best_iteration, self.stopped, shared
        )
        assert self.K_start is not None  # final_state says so
        return with_warnings(outcome, self.identification, final.K, self.K_start)


def _diverged(loss: float, best: float) -> bool:
    """Past DIVERGENCE_FACTOR times the best, and by more than DIVERGENCE_FLOOR (internal units,
    where K = 0 has an action loss of about 1): a best of 1e-24 (a noiseless expert) rising to
    1e-12 is rounding, not divergence."""
    return not math.isfinite(loss) or (loss > DIVERGENCE_FACTOR * best and loss - best > DIVERGENCE_FLOOR)


def _D_from_data(spec: FitSpec) -> bool:
    return spec.layer == "robust" and "D" not in spec.known and "D" not in spec.init


def _policy_gain(gains: torch.Tensor) -> torch.Tensor:
    """The policy's gain: K, or a plan's first gain."""
    return gains if gains.ndim == 2 else gains[0]


def _first_gain(objective: _Objective) -> torch.Tensor:
    try:
        return objective.gains()
    except (RobustLQRError, LinAlgError) as error:
        raise FitError(f"iteration 1: {error}") from error


def _shrink_until_solvable(
    module: LQRParameters, K_cloned: torch.Tensor, shrinks: dict[Hashable, float] | None = None
) -> float:
    """Multiply the identified D by 4 until the robust program is feasible (`robust_solvable`);
    the total factor (1 if it was at once), found once per starting values in `shrinks`. Past
    4^HALVINGS, a FitError that says what to do."""
    D = module.parameters_by_name["D"]
    original = D().detach().clone()
    v = {name: value.detach() for name, value in module.values().items()}
    key = tuple((name, v[name].numpy().tobytes()) for name in sorted(v))
    if shrinks is not None and key in shrinks:
        factor = shrinks[key]
        D.load_state_dict(type(D)(factor * original, *_structure_of(D)).state_dict())
        return factor

    def solvable(radius: float) -> bool:
        return robust_solvable(v["A_bar"], v["B_bar"], v["Q"], v["R"], original / radius**2, v["sigma"])

    radius = largest_solvable_radius(solvable)
    if radius is None:
        closed_loop = float(spectral_radius(v["A_bar"], v["B_bar"], K_cloned))
        why = (
            f"; with the identified model, even the behaviour-cloned gain gives an unstable closed loop"
            f" (spectral radius {closed_loop:.4g}): the data are too few, or excite too little, to"
            " place the model"
            if closed_loop >= 1
            else ""
        )
        raise FitError(
            "no gain is robustly stabilising even over the data's confidence set with"
            f" 1/{2**HALVINGS} of its radius (D multiplied by {4**HALVINGS:g}){why}. More or more"
            " varied demonstrations would help; or fit without the robust layer (layer dare)"
        )
    factor = radius**-2
    if shrinks is not None:
        shrinks[key] = factor
    D.load_state_dict(type(D)(factor * original, *_structure_of(D)).state_dict())
    return factor


def _structure_of(parameter: nn.Module) -> tuple[str, ...]:
    """The extra constructor arguments that rebuild a parameter of the same kind."""
    return (cast(str, parameter.structure),) if hasattr(parameter, "structure") else ()


def _require_finite(tensor: torch.Tensor, what: str) -> None:
    if not bool(torch.isfinite(tensor).all()):
        raise FitError(
            f"the {what} is not finite: the demonstrations or the learned model's rollouts overflow"
            " float64 (demonstrations that diverge cannot be imitated by a stabilising gain)"
        )


def _copies(parameters: list[nn.Parameter]) -> list[torch.Tensor]:
    """The parameters' values, which later steps cannot change (the module's other values are
    known ones: they never change)."""
    return [p.detach().clone() for p in parameters]


def _restore(parameters: list[nn.Parameter], values: list[torch.Tensor]) -> None:
    with torch.no_grad():
        for p, value in zip(parameters, values, strict=True):
            p.copy_(value)


def _snapshot(state: Any) -> Any:
    """A copy of a module's or an optimizer's state dict that later steps cannot change: its
    tensors cloned (the optimizer updates its moments in place), the rest rebuilt or shared
    (numbers, strings and tuples are immutable): a fifth of copy.deepcopy's time."""
    if isinstance(state, torch.Tensor):
        return state.detach().clone()
    if isinstance(state, dict):
        return {key: _snapshot(value) for key, value in state.items()}
    if isinstance(state, list):
        return [_snapshot(value) for value in state]
    return state


def _retake_previous_step(
    parameters: list[nn.Parameter], optimizer: torch.optim.Optimizer, previous: _Step, lr_factor: float
) -> None:
    """Back to the parameters before the last step, and take that step again, smaller."""
    _restore(parameters, previous.values)
    optimizer.load_state_dict(_snapshot(previous.optimizer_state))
    for p, g in zip(parameters, previous.gradients, strict=True):
        p.grad = None if g is None else g.clone()
    learning_rates = [group["lr"] for group in optimizer.param_groups]
    for group in optimizer.param_groups:
        group["lr"] *= lr_factor
    optimizer.step()
    for group, lr in zip(optimizer.param_groups, learning_rates, strict=True):
        group["lr"] = lr
