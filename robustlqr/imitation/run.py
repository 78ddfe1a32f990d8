"""One fit's training, an iteration at a time (`Run`), and what it is made of: the objective
through the spec's layer (`Objective`), the data's preparation (`prepared`), the model losses
against a known truth (`ModelLosses`), the step it can take again (`Step`), the best iterate
(`Best`) and what the fits of a group prepare once (`Shared`). `engine.fit` runs one `Run`,
`engine.fit_group` several side by side.
"""

import functools
import json
import math
from collections.abc import Callable, Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import torch
from torch import nn

from robustlqr import F64
from robustlqr._checks import ArrayLike
from robustlqr.assessment import spectral_radius
from robustlqr.errors import LinAlgError, RobustLQRError, ShapeError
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
)
from robustlqr.imitation.phases import phase
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import FitSpec, check_planned_steps, preparation_key
from robustlqr.imitation.starting import starting_values
from robustlqr.layers import RobustLQRSolution
from robustlqr.params import LAYER_FUNCTIONS, LQRParameters

# A held-out loss this many times its best so far (or not finite) is divergence: back off.
DIVERGENCE_FACTOR = 10.0
DIVERGENCE_FLOOR = 1e-6
MAX_BACKOFFS = 4


class FitError(RobustLQRError):
    """The fit could not go on (the layer failed at the start, or at the last good parameters)."""


Callback = Callable[[IterationReport], bool | None]


@dataclass(frozen=True)
class Step:
    """What a step is taken again from: the parameters' values before it, the optimizer's state
    and the gradients there, and the layer's solution there (the robust layer's warm start; a
    retaken step starts Newton from the parameters the layer solved, not from a failed try's)."""

    values: list[torch.Tensor]
    optimizer_state: dict[str, Any]
    gradients: list[torch.Tensor | None]
    solution: RobustLQRSolution | None


def make_optimizer(spec: FitSpec, parameters: Iterable[torch.Tensor], lr: float) -> torch.optim.Optimizer:
    o = spec.optimizer
    if o.name == "rmsprop":
        return torch.optim.RMSprop(parameters, lr=lr, momentum=o.momentum)
    if o.name == "adam":
        return torch.optim.Adam(parameters, lr=lr)
    return torch.optim.SGD(parameters, lr=lr, momentum=o.momentum)


class Objective:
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
        """The gains at the module's parameters: the layer called on a batch of one, as a group's
        stacked call calls it on this fit's row (the layers' arithmetic on a row does not depend
        on the other rows), so that a fit alone and the same fit in a group compute alike."""
        values = {name: value[None] for name, value in self.module.values().items()}
        warm = RobustLQRSolution.stack([self.warm_start])
        solution = self.layer(values, x0=self.x0, horizon=self.horizon, warm_start=warm)
        if isinstance(solution, RobustLQRSolution):
            self.warm_start = solution.part(0)
        return solution.K[0]

    def bound(self) -> float | None:
        """The robust layer's bound at the last parameters it solved (None for the others)."""
        return None if self.warm_start is None else float(self.warm_start.cost.detach())

    def loss(self, gains: torch.Tensor, batch: TrajectoryBatch) -> torch.Tensor:
        plan = self.spec.layer == "finite_horizon"
        if self.spec.loss == "action":
            return action_loss(gains, batch, plan)
        v = self.module.values()
        return trajectory_loss(v["A_bar"], v["B_bar"], gains, batch, plan)


class ModelLosses:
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


def group_key(spec: FitSpec) -> str:
    """Specs with the same key can be trained side by side on the same demonstrations
    (`fit_group`): the same layer and planning horizon. Everything else may differ (learning
    rates, optimizers, seeds, iterations, losses, what is learned, known or given, D's
    structure): it is each fit's own."""
    return json.dumps({"layer": spec.layer, "horizon": spec.horizon}, sort_keys=True)


def named_tensors(module: LQRParameters) -> dict[str, torch.Tensor]:
    """The module's parameters and buffers by name, parameters first (the optimizer's order)."""
    return dict(module.named_parameters()) | dict(module.named_buffers())


def finite_or_inf(loss: float) -> float:
    """A loss that is not finite as +inf: never a best iterate, and compared as the worst."""
    return loss if math.isfinite(loss) else math.inf


@dataclass(frozen=True)
class PreparedData:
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


def prepared(spec: FitSpec, trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]]) -> PreparedData:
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
    return PreparedData(
        scaling, training, validation, identification, checks, behaviour_cloning(training), n, m, longest
    )


@dataclass
class Shared:
    """What the fits of a group (`fit_group`) compute once and share, each keyed by what it
    depends on beside the demonstrations: the prepared data by `preparation_key`, the shrink
    factor of a set by the starting values, and what the outcomes judge once (`outcome.Judged`)."""

    data: dict[Hashable, PreparedData] = field(default_factory=dict)
    shrinks: dict[Hashable, float] = field(default_factory=dict)
    judged: Judged = field(default_factory=Judged)


@dataclass(frozen=True)
class Best:
    """The best iterate so far: its loss on the selection batch, iteration, module state, and the
    gain and robust bound (None for another layer) the layer gave at it."""

    loss: float
    iteration: int
    state: list[torch.Tensor]  # the parameters' values
    K: torch.Tensor
    bound: float | None


class Run:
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
        shared: "Shared | None" = None,
    ) -> None:
        """`shared`: what other fits of a group on the same demonstrations computed (the data's
        preparation by split, the shrunk set by starting values), to compute once."""
        key = preparation_key(spec)
        data = shared.data.get(key) if shared is not None else None
        if data is None:
            data = prepared(spec, trajectories)
            if shared is not None:
                shared.data[key] = data
        scaling, identification, checks = data.scaling, data.identification, data.checks
        training, validation, K_cloned, n = data.training, data.validation, data.K_cloned, data.n
        # The known and initial values as tensors, checked against this data: the library's check for
        # its callers (a fit the service queued was checked against the same n and m when it came in).
        given = spec.check_dimensions(n, data.m)
        check_planned_steps(spec, data.longest)
        start, started_from = starting_values(
            spec, given, identification, K_cloned, validation or training, scaling, n
        )
        assert spec.learn is not None  # FitSpec's validation fills it in
        module = LQRParameters(**start, learn=spec.learn, D_structure=spec.D_structure)
        self.objective = Objective(spec, module, n, data.longest)
        shrinks = shared.shrinks if shared is not None else None
        shrink = shrink_until_solvable(module, K_cloned, shrinks) if D_from_data(spec) else 1.0
        self.K_start: torch.Tensor | None = None  # `start` solves it
        self.bound_start: float | None = None
        self.spec, self.module, self.truth, self.callback = spec, module, ground_truth, callback
        self.model_losses = ModelLosses(module, scaling, ground_truth, n)
        self.scaling, self.identification = scaling, identification
        self.training, self.validation = training, validation
        validation_batch = TrajectoryBatch.of(validation) if validation else None
        self.held_out = validation_batch is not None
        self.training_batch = TrajectoryBatch.of(training)  # minibatches are rows of it
        self.selection_batch = validation_batch or self.training_batch  # chooses the best iterate
        self.parameters = list(module.parameters())
        self.lr = spec.optimizer.lr
        self.optimizer = make_optimizer(spec, self.parameters, self.lr) if self.parameters else None
        self.sampler = torch.Generator().manual_seed(spec.seed + 1)
        self.batch = self.selection_batch
        self.history: list[IterationReport] = []
        self.previous: Step | None = None  # before the last step
        # (loss on selection_batch, iteration, module state) of the best iterate so far
        self.best: Best | None = None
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
                gains = first_gain(self.objective)
        self.K_start = policy_gain(gains)
        self.bound_start = self.objective.bound()

    @property
    def going(self) -> bool:
        return not self.stopped and self.iteration < self.iterations

    @functools.cached_property
    def kind(self) -> Hashable | None:
        """What runs stacked in a `Cohort` share: the layer (not a plan's, whose gains carry a
        horizon), loss, minibatch size, optimizer but for its learning rate, step retries,
        parameters (which are learned, their shapes) and the data's shapes; None for a run with
        nothing to learn or a plan."""
        spec = self.spec
        if self.optimizer is None or spec.layer == "finite_horizon":
            return None
        tensors = tuple(
            (name, tuple(t.shape), t.requires_grad) for name, t in named_tensors(self.module).items()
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
        require_finite(loss, "training loss")
        loss.backward()  # type: ignore[no-untyped-call]
        self.require_finite_gradients()
        return gains, loss

    def require_finite_gradients(self) -> None:
        for p in self.parameters:
            if p.grad is not None:
                require_finite(p.grad, "gradient")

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
            restore(self.parameters, self.previous.values)
            self.optimizer = make_optimizer(self.spec, self.parameters, self.lr)

    def end_iteration(self, gains: torch.Tensor, loss: torch.Tensor) -> None:
        """Judge the iterate on the selection batch, report it, keep it if it is the best, back off
        if it diverged, else step; the callback may stop the fit."""
        assert self.optimizer is not None
        with torch.no_grad():
            selection_loss = finite_or_inf(float(self.objective.loss(gains, self.selection_batch)))
        K = policy_gain(gains)
        report = IterationReport(
            iteration=self.iteration + 1,
            total=self.iterations,
            train_loss=float(loss.detach()),
            validation_loss=selection_loss if self.held_out else None,
            model_losses=self.model_losses(K),
        )
        self.history.append(report)
        best = self.best
        if best is not None and diverged(selection_loss, best.loss) and len(self.backoffs) < MAX_BACKOFFS:
            # Back to the best iterate with half the learning rate and no momentum, instead of a
            # step from this iterate's gradients.
            self.record_backoff(selection_loss, best)
            restore(self.parameters, best.state)
            self.optimizer = make_optimizer(self.spec, self.parameters, self.lr)
            self.objective.warm_start = None  # the parameters are far from the last solution's
            self.previous = None
        else:
            if best is None or selection_loss < best.loss:
                state = _copies(self.parameters)
                bound = self.objective.bound()
                self.best = Best(selection_loss, self.iteration + 1, state, K.detach().clone(), bound)
            self.previous = Step(
                _copies(self.parameters),
                snapshot(self.optimizer.state_dict()),
                [None if p.grad is None else p.grad.clone() for p in self.parameters],
                self.objective.warm_start,
            )
            self.optimizer.step()
        self.iteration += 1
        if self.callback is not None and self.callback(report):
            self.stopped = True

    def record_backoff(self, selection_loss: float, best: Best) -> None:
        """This iteration's back-off to `best` noted, the learning rate halved (the caller puts
        the parameters back)."""
        self.lr /= 2
        self.backoffs.append(Backoff(self.iteration + 1, selection_loss, best.loss, best.iteration, self.lr))

    def final_state(self) -> FinalState:
        """The fit at its end: the best iterate's parameters loaded (its gain as the layer gave it
        then)."""
        assert self.K_start is not None  # started before its first iteration
        if self.best is not None:
            restore(self.parameters, self.best.state)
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


def diverged(loss: float, best: float) -> bool:
    """Past DIVERGENCE_FACTOR times the best, and by more than DIVERGENCE_FLOOR (internal units,
    where K = 0 has an action loss of about 1): a best of 1e-24 (a noiseless expert) rising to
    1e-12 is rounding, not divergence."""
    return not math.isfinite(loss) or (loss > DIVERGENCE_FACTOR * best and loss - best > DIVERGENCE_FLOOR)


def D_from_data(spec: FitSpec) -> bool:
    return spec.layer == "robust" and "D" not in spec.known and "D" not in spec.init


def policy_gain(gains: torch.Tensor) -> torch.Tensor:
    """The policy's gain: K, or a plan's first gain."""
    return gains if gains.ndim == 2 else gains[0]


def first_gain(objective: Objective) -> torch.Tensor:
    try:
        return objective.gains()
    except (RobustLQRError, LinAlgError) as error:
        raise FitError(f"iteration 1: {error}") from error


def shrink_until_solvable(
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
        phase(f"preparing: the set's radius shrunk to {radius:.3g} until the robust program solves")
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


def require_finite(tensor: torch.Tensor, what: str) -> None:
    if not bool(torch.isfinite(tensor).all()):
        raise FitError(
            f"the {what} is not finite: the demonstrations or the learned model's rollouts overflow"
            " float64 (demonstrations that diverge cannot be imitated by a stabilising gain)"
        )


def _copies(parameters: list[nn.Parameter]) -> list[torch.Tensor]:
    """The parameters' values, which later steps cannot change (the module's other values are
    known ones: they never change)."""
    return [p.detach().clone() for p in parameters]


def restore(parameters: list[nn.Parameter], values: list[torch.Tensor]) -> None:
    with torch.no_grad():
        for p, value in zip(parameters, values, strict=True):
            p.copy_(value)


def snapshot(state: Any) -> Any:
    """A copy of a module's or an optimizer's state dict that later steps cannot change: its
    tensors cloned (the optimizer updates its moments in place), the rest rebuilt or shared
    (numbers, strings and tuples are immutable): a fifth of copy.deepcopy's time."""
    if isinstance(state, torch.Tensor):
        return state.detach().clone()
    if isinstance(state, dict):
        return {key: snapshot(value) for key, value in state.items()}
    if isinstance(state, list):
        return [snapshot(value) for value in state]
    return state


def _retake_previous_step(
    parameters: list[nn.Parameter], optimizer: torch.optim.Optimizer, previous: Step, lr_factor: float
) -> None:
    """Back to the parameters before the last step, and take that step again, smaller."""
    restore(parameters, previous.values)
    optimizer.load_state_dict(snapshot(previous.optimizer_state))
    for p, g in zip(parameters, previous.gradients, strict=True):
        p.grad = None if g is None else g.clone()
    learning_rates = [group["lr"] for group in optimizer.param_groups]
    for group in optimizer.param_groups:
        group["lr"] *= lr_factor
    optimizer.step()
    for group, lr in zip(optimizer.param_groups, learning_rates, strict=True):
        group["lr"] = lr
