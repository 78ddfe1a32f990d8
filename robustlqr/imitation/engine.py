"""Fit a controller to demonstrations through a differentiable LQR layer.

    result = fit(spec, trajectories, ground_truth=None, callback=None)

1. The demonstrations are put in internal units (`scaling`: states and actions divided by their
   RMS, an exact change of coordinates, so the units of the data do not change K).
2. A model is identified from the training demonstrations by least squares (`identify`):
   A_hat, B_hat, sigma_hat and the confidence set D_hat. Every parameter that is not given
   starts there (Q and R: the identity). For the robust layer, a D_hat so large that no gain
   is robustly stabilising is shrunk (multiplied by 4 until the program solves) and the result
   says so.
3. Per iteration: the layer turns the current parameters into gains, the loss compares them
   with a minibatch of demonstrations, backward, one optimizer step, and a report to the
   callback (which may stop the fit). A step whose next parameters make the layer fail (an
   infeasible SDP, a non-finite loss) is taken again from the previous parameters with half the
   learning rate, up to `spec.max_step_retries` times; then it is rejected: the fit stays at the
   previous parameters, which the layer solved, with the optimizer's momentum reset. So a fit
   that started never dies of a step, and parameters are never left NaN. The fit keeps the
   iterate with the lowest validation loss (training loss without validation data).
4. The result has the gain and parameters in the user's units, the identification, two
   baselines (behaviour cloning by least squares, and the LQR gain of the identified model)
   with their validation action errors beside the learned gain's, and `warnings` for a gain
   that is worse than both, destabilises the identified model, or never moved.

The same spec, data and seed give the same result.
"""

import copy
import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeAlias, cast

import torch
from torch import nn

from robustlqr import F64
from robustlqr._checks import ArrayLike
from robustlqr.assessment import spectral_radius, worst_case_bound
from robustlqr.errors import InfeasibleError, NotStabilizableError, RobustLQRError, SolverError
from robustlqr.imitation.data import Trajectory, TrajectoryBatch, check_demonstrations, split
from robustlqr.imitation.expert import UncertainSystem, validation_cost
from robustlqr.imitation.identify import Identification, identify, regression
from robustlqr.imitation.losses import action_loss, trajectory_loss
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import FitSpec
from robustlqr.implicit import stein
from robustlqr.layers import FiniteHorizonSolution, LQRSolution, RobustLQRSolution, dare_lqr
from robustlqr.params import LQRParameters

SHRINK_FACTOR = 4.0
MAX_SHRINKS = 12
UNMOVED_TOLERANCE = 1e-9
# A learned gain is "worse than every baseline" past this relative margin: action errors that
# close differ by the demonstrations' noise, not by the method.
BASELINE_MARGIN = 0.05

# torch.linalg takes LinAlgError from torch._C without re-exporting it, and torch._C's stubs omit it.
_LinAlgError: type[RuntimeError] = torch.linalg.LinAlgError  # type: ignore[attr-defined]


class FitError(RobustLQRError):
    """The fit could not go on (the layer failed at the start, or at the last good parameters)."""


@dataclass(frozen=True)
class IterationReport:
    """What the callback hears after each iteration (losses at the iteration's parameters, in
    the engine's internal units: the data divided by its RMS)."""

    iteration: int
    total: int
    train_loss: float
    validation_loss: float | None
    model_losses: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "iteration": self.iteration,
            "total": self.total,
            "train_loss": self.train_loss,
            "validation_loss": self.validation_loss,
            "model_losses": self.model_losses,
        }


@dataclass(frozen=True)
class Baseline:
    """A gain from a simple method, and its action error (as `FitOutcome.action_error`); K is
    None when the method has no gain for these data (an identified model that is not
    stabilisable)."""

    K: torch.Tensor | None
    action_error: float | None

    def as_dict(self) -> dict[str, Any]:
        return {"K": None if self.K is None else self.K.tolist(), "action_error": self.action_error}


@dataclass(frozen=True)
class FitOutcome:
    """The learned gain K (u = K x; a plan's first gain for the finite-horizon layer), every
    parameter's final value, the history, and how the gain behaves: `worst_case_cost` (the
    robust layer's bound, or for another layer the certificate of its gain over the set D; +inf
    if none exists), the nominal closed loop's spectral radius, `validation_cost` on the true
    system when one is given. All in the user's units. The gain and parameters are those of the
    iteration with the lowest loss on the validation demonstrations (on all the training ones
    when none are held out), `best_iteration`, not necessarily the last: a fit never ends with a
    higher held-out loss than it started with.

    `action_error`: sqrt(sum |u - K x|^2 / sum |u|^2) over the validation demonstrations (the
    training ones when none are held out: `action_error_on`), beside the same for each of
    `baselines` ("behaviour_cloning", "identified_lqr"). `identification`: the model identified
    from the training demonstrations. `uncertainty_radius`: the largest spectral norm of
    [A, B] - [A_bar, B_bar] over the final set D (user units; None without D), and
    `relative_uncertainty_radius` the same in internal units over |[A_bar, B_bar]|.
    `started_from`: where A_bar, B_bar started (`starting_values`), in words.
    `D_shrink_factor`: what the identified D was multiplied by before the fit to make the robust
    program solvable (1: not at all). `steps_shortened`, `steps_rejected`: iterations whose step
    was taken again smaller, and those whose step was given up. `warnings`: what the user must
    know about the gain (empty: nothing)."""

    K: torch.Tensor
    parameters: dict[str, torch.Tensor]
    history: list[IterationReport]
    worst_case_cost: float | None
    spectral_radius: float
    validation_cost: float | None
    iterations: int
    best_iteration: int | None
    stopped: bool
    identification: Identification
    action_error: float
    action_error_on: str
    baselines: dict[str, Baseline]
    uncertainty_radius: float | None
    relative_uncertainty_radius: float | None
    started_from: str
    D_shrink_factor: float
    steps_shortened: int
    steps_rejected: int
    warnings: list[str]

    def diagnostics(self) -> dict[str, Any]:
        """Everything about the fit beyond the gain, parameters and history, JSON-ready."""
        i = self.identification
        return {
            "identification": {
                "A_hat": i.A_hat.tolist(),
                "B_hat": i.B_hat.tolist(),
                "sigma_hat": float(i.sigma_hat),
                "D_hat": i.D_hat.tolist(),
                "D_condition": i.D_condition,
                "confidence": i.confidence,
                "samples": i.samples,
                "rank": i.rank,
                "identifiable": i.identifiable,
            },
            "action_error": self.action_error,
            "action_error_on": self.action_error_on,
            "baselines": {name: b.as_dict() for name, b in self.baselines.items()},
            "uncertainty_radius": self.uncertainty_radius,
            "relative_uncertainty_radius": self.relative_uncertainty_radius,
            "started_from": self.started_from,
            "D_shrink_factor": self.D_shrink_factor,
            "steps_shortened": self.steps_shortened,
            "steps_rejected": self.steps_rejected,
            "best_iteration": self.best_iteration,
        }

    def as_dict(self) -> dict[str, Any]:
        return {
            "K": self.K.tolist(),
            "parameters": {k: v.tolist() for k, v in self.parameters.items()},
            "history": [h.as_dict() for h in self.history],
            "worst_case_cost": self.worst_case_cost,
            "spectral_radius": self.spectral_radius,
            "validation_cost": self.validation_cost,
            "iterations": self.iterations,
            "stopped": self.stopped,
            "warnings": self.warnings,
            **self.diagnostics(),
        }


Callback = Callable[[IterationReport], bool | None]
_Step: TypeAlias = tuple[dict[str, Any], dict[str, Any], list[torch.Tensor | None]]
"""(module state, optimizer state, gradients): what a step is taken again from."""


def starting_values(
    spec: FitSpec,
    given: dict[str, torch.Tensor],
    identification: Identification,
    K_cloned: torch.Tensor,
    held_out: list[Trajectory],
    scaling: Scaling,
    n: int,
) -> tuple[dict[str, torch.Tensor], str]:
    """Internal-unit values of every parameter: the given ones (known, init), else the
    identified ones (A_bar, B_bar, sigma, D), else Q = R = I in the user's units. A learned
    diagonal D that starts from the identified (full) D_hat starts from the largest multiple of
    diag(D_hat) below D_hat, so its set still contains the confidence set.

    A_bar, B_bar (when neither is given) may start instead from the model that makes the
    behaviour-cloned gain K_cloned optimal (`_model_of_the_cloned_gain`): always when the data do
    not identify [A, B]; for the nominal layers also when its LQR gain has the lower action error
    on `held_out` than the identified model's. (Q = I in the data's units need not be the
    expert's cost: in millimetres and degrees the identified model's LQR gain is far from the
    expert's, while the cloned gain's model reproduces the expert's gain and the identified
    closed loop. The robust layer keeps the identified model, the centre of the data's set.)
    Also returns where A_bar, B_bar started, in words."""
    m = identification.B_hat.shape[1]
    identified = {
        "A_bar": identification.A_hat,
        "B_bar": identification.B_hat,
        "D": identification.D_hat,
        "sigma": identification.sigma_hat,
    }
    assert spec.learn is not None  # FitSpec's validation fills it in
    if "D" in spec.learn and spec.D_structure == "diagonal":
        identified["D"] = _diagonal_inside(identification.D_hat)
    values = {
        "Q": scaling.to_internal("Q", torch.eye(n, dtype=F64), n),
        "R": scaling.to_internal("R", torch.eye(m, dtype=F64), n),
    } | identified
    values |= {name: scaling.to_internal(name, value, n) for name, value in given.items()}
    if {"A_bar", "B_bar"} & set(given):
        return values, "the given values"
    cloned = _model_of_the_cloned_gain(identification, K_cloned, values["Q"], values["R"])
    if cloned and (not identification.identifiable or _fits_better(spec, K_cloned, values, held_out)):
        return values | cloned, "the model whose LQR gain is the behaviour-cloned one"
    return values, "the identified model"


def _fits_better(
    spec: FitSpec, K_cloned: torch.Tensor, values: dict[str, torch.Tensor], held_out: list[Trajectory]
) -> bool:
    """Whether, for a nominal layer, the cloned gain (the LQR gain of its model) has a lower
    action error on `held_out` than the LQR gain of the identified model in `values`."""
    if spec.layer == "robust":
        return False
    try:
        identified = dare_lqr(values["A_bar"], values["B_bar"], values["Q"], values["R"]).K
    except RobustLQRError:
        return True
    return action_error(K_cloned, held_out) < action_error(identified, held_out)


def _model_of_the_cloned_gain(
    identification: Identification, K: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Among the models the data cannot tell apart (those with the identified closed loop
    A_cl = A_hat + B_hat K), the one whose LQR gain for (Q, R) is K, when it exists.

    With P = A_cl^T P A_cl + Q + K^T R K (the closed loop's cost-to-go), K is the LQR gain of
    (A, B) = (A_cl - B K, B) exactly when R K = -B^T P A_cl, so B = -(P A_cl)^-T K^T R. For the
    data of a noiseless LQR expert with these Q and R this is the true model. Nothing (the
    minimum-norm model stays) if A_cl is unstable or P A_cl singular."""
    A_cl = identification.A_hat + identification.B_hat @ K
    try:
        P = stein(A_cl.mT, Q + K.mT @ R @ K)
        B: torch.Tensor = -torch.linalg.solve((P @ A_cl).mT, K.mT @ R)
    except (RobustLQRError, _LinAlgError):
        return {}
    A = A_cl - B @ K
    if not (bool(torch.isfinite(A).all()) and bool(torch.isfinite(B).all())):
        return {}
    return {"A_bar": A, "B_bar": B}


def _diagonal_inside(D: torch.Tensor) -> torch.Tensor:
    """lambda_min(S^-1 D S^-1) S^2 with S^2 = diag(D): a diagonal matrix below D."""
    scale = D.diagonal().rsqrt()
    correlation = scale[:, None] * D * scale[None, :]
    smallest: torch.Tensor = torch.linalg.eigvalsh(correlation)[0]
    return smallest * torch.diag(D.diagonal())


def _optimizer(spec: FitSpec, parameters: Iterable[nn.Parameter]) -> torch.optim.Optimizer:
    o = spec.optimizer
    if o.name == "rmsprop":
        return torch.optim.RMSprop(parameters, lr=o.lr, momentum=o.momentum)
    if o.name == "adam":
        return torch.optim.Adam(parameters, lr=o.lr)
    return torch.optim.SGD(parameters, lr=o.lr, momentum=o.momentum)


class _Objective:
    """Gains from the module's current parameters, and the loss on a batch. The robust layer
    starts from its previous solution: parameters move little per step, so Newton needs a few
    iterations instead of a cold start."""

    def __init__(self, spec: FitSpec, module: LQRParameters, longest: int):
        self.spec, self.module = spec, module
        self.horizon = spec.horizon or longest
        self._last_robust: RobustLQRSolution | None = None

    def gains(self) -> torch.Tensor:
        if self.spec.layer == "finite_horizon":
            n = self.module.values()["A_bar"].shape[0]
            plan: FiniteHorizonSolution = self.module(
                "finite_horizon", x0=torch.zeros(n, dtype=F64), horizon=self.horizon
            )
            return plan.K
        if self.spec.layer == "robust":
            robust: RobustLQRSolution = self.module("robust", warm_start=self._last_robust)
            self._last_robust = robust
            return robust.K
        nominal: LQRSolution = self.module(self.spec.layer)
        return nominal.K

    def gain(self) -> torch.Tensor:
        """The policy's gain: K, or a plan's first gain."""
        gains = self.gains()
        return gains if gains.ndim == 2 else gains[0]

    def loss(self, gains: torch.Tensor, batch: TrajectoryBatch) -> torch.Tensor:
        if self.spec.loss == "action":
            return action_loss(gains, batch)
        v = self.module.values()
        return trajectory_loss(v["A_bar"], v["B_bar"], gains, batch)


def _model_losses(
    module: LQRParameters, scaling: Scaling, truth: UncertainSystem | None, K: torch.Tensor
) -> dict[str, float]:
    """Frobenius distances of A_bar, B_bar, D and K (user units) to the truth, relative to the
    truth's norm (absolute where the truth is zero: a relative distance to zero is infinite)."""
    if truth is None:
        return {}
    n = K.shape[1]
    values = {name: scaling.to_user(name, value, n) for name, value in module.values().items()}
    K = scaling.to_user("K", K, n)
    pairs = {"A_bar": truth.A_bar, "B_bar": truth.B_bar, "D": truth.D}
    if truth.K is not None:
        pairs["K"] = truth.K
    current = values | {"K": K}
    distances = {}
    for name, target in pairs.items():
        if name in current:
            distance, scale = float((current[name].detach() - target).norm()), float(target.norm())
            distances[name] = distance / scale if scale > 0 else distance
    return distances


def fit(
    spec: FitSpec,
    trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]],
    ground_truth: UncertainSystem | None = None,
    callback: Callback | None = None,
) -> FitOutcome:
    trajectories, n, m = check_demonstrations(trajectories)
    given = spec.check_dimensions(n, m)
    scaling = Scaling.of(trajectories)
    training, validation = split(scaling.trajectories(trajectories), spec.validation_fraction, spec.seed)
    identification = identify(training, spec.confidence)
    K_cloned = behaviour_cloning(training)
    start, started_from = starting_values(
        spec, given, identification, K_cloned, validation or training, scaling, n
    )
    assert spec.learn is not None  # FitSpec's validation fills it in
    module = LQRParameters(**start, learn=spec.learn, D_structure=spec.D_structure)
    objective = _Objective(spec, module, max(t.length for t in trajectories))
    shrink = _shrink_until_solvable(spec, module, objective) if _D_from_data(spec) else 1.0
    with torch.no_grad():
        K_start = _first_gain(objective)
    validation_batch = TrajectoryBatch.of(validation) if validation else None
    selection_batch = validation_batch or TrajectoryBatch.of(training)  # chooses the best iterate
    parameters = list(module.parameters())
    optimizer = _optimizer(spec, parameters) if parameters else None
    sampler = torch.Generator().manual_seed(spec.seed + 1)
    history: list[IterationReport] = []
    previous: _Step | None = None  # (module state, optimizer state, gradients) before the last step
    # (loss on selection_batch, iteration, module state) of the best iterate so far
    best: tuple[float, int, dict[str, Any]] | None = None
    stopped = False
    shortened = rejected = 0

    iterations = spec.iterations if parameters else 0
    iteration = 0
    while iteration < iterations:
        chosen = torch.randperm(len(training), generator=sampler)[: spec.batch_size].tolist()
        batch = TrajectoryBatch.of([training[i] for i in chosen])
        assert optimizer is not None  # iterations > 0 only with parameters
        for attempt in range(spec.max_step_retries + 2):
            try:
                optimizer.zero_grad()
                gains = objective.gains()
                loss = objective.loss(gains, batch)
                _require_finite(loss, "training loss")
                loss.backward()  # type: ignore[no-untyped-call]
                for p in parameters:
                    if p.grad is not None:
                        _require_finite(p.grad, "gradient")
                break
            except (RobustLQRError, _LinAlgError) as error:
                if previous is None or attempt > spec.max_step_retries:
                    where = " (at the last parameters the layer solved)" if previous else ""
                    raise FitError(f"iteration {iteration + 1}: {error}{where}") from error
                if attempt < spec.max_step_retries:
                    shortened += attempt == 0
                    _retake_previous_step(module, optimizer, previous, lr_factor=0.5 ** (attempt + 1))
                else:  # give the step up: back to the parameters the layer solved, no momentum
                    rejected += 1
                    module.load_state_dict(previous[0])
                    optimizer = _optimizer(spec, parameters)
        with torch.no_grad():
            selection_loss = float(objective.loss(gains, selection_batch))
        validation_loss = selection_loss if validation_batch else None
        if best is None or selection_loss < best[0]:
            best = (selection_loss, iteration + 1, copy.deepcopy(module.state_dict()))
        K = gains if gains.ndim == 2 else gains[0]
        report = IterationReport(
            iteration=iteration + 1,
            total=iterations,
            train_loss=float(loss.detach()),
            validation_loss=validation_loss,
            model_losses=_model_losses(module, scaling, ground_truth, K),
        )
        history.append(report)
        previous = (
            copy.deepcopy(module.state_dict()),
            copy.deepcopy(optimizer.state_dict()),
            [None if p.grad is None else p.grad.clone() for p in parameters],
        )
        optimizer.step()
        iteration += 1
        if callback is not None and callback(report):
            stopped = True
            break

    if best is not None:
        module.load_state_dict(best[2])
    outcome = _Outcome(
        spec,
        objective,
        module,
        scaling,
        identification,
        training,
        validation,
        K_start,
        K_cloned,
        started_from,
        shrink,
        shortened,
        rejected,
    )
    return outcome.result(history, ground_truth, iteration, best[1] if best else None, stopped)


def _D_from_data(spec: FitSpec) -> bool:
    return spec.layer == "robust" and "D" not in spec.known and "D" not in spec.init


def _first_gain(objective: _Objective) -> torch.Tensor:
    try:
        return objective.gain()
    except (RobustLQRError, _LinAlgError) as error:
        raise FitError(f"iteration 1: {error}") from error


def _shrink_until_solvable(spec: FitSpec, module: LQRParameters, objective: _Objective) -> float:
    """Multiply the identified D by SHRINK_FACTOR until the robust program is feasible; the
    total factor (1 if it was at once). Past MAX_SHRINKS times, a FitError with the layer's."""
    D = module.parameters_by_name["D"]
    original = D().detach().clone()
    for shrinks in range(MAX_SHRINKS + 1):
        factor = SHRINK_FACTOR**shrinks
        D.load_state_dict(type(D)(factor * original, *_structure_of(D)).state_dict())
        try:
            with torch.no_grad():
                objective.gains()
            return factor
        except (InfeasibleError, SolverError) as error:
            if shrinks == MAX_SHRINKS:
                raise FitError(
                    f"no gain is robustly stabilising even over the data's confidence set made"
                    f" {factor:g} times smaller (D multiplied by that): {error}"
                ) from error
    raise AssertionError("unreachable")


def _structure_of(parameter: nn.Module) -> tuple[str, ...]:
    """The extra constructor arguments that rebuild a parameter of the same kind."""
    return (cast(str, parameter.structure),) if hasattr(parameter, "structure") else ()


def _require_finite(tensor: torch.Tensor, what: str) -> None:
    if not bool(torch.isfinite(tensor).all()):
        raise FitError(
            f"the {what} is not finite: the demonstrations or the learned model's rollouts overflow"
            " float64 (demonstrations that diverge cannot be imitated by a stabilising gain)"
        )


def _retake_previous_step(
    module: LQRParameters, optimizer: torch.optim.Optimizer, previous: _Step, lr_factor: float
) -> None:
    """Back to the parameters before the last step, and take that step again, smaller."""
    module_state, optimizer_state, gradients = previous
    module.load_state_dict(module_state)
    optimizer.load_state_dict(copy.deepcopy(optimizer_state))
    for p, g in zip(optimizer.param_groups[0]["params"], gradients, strict=True):
        p.grad = None if g is None else g.clone()
    learning_rates = [group["lr"] for group in optimizer.param_groups]
    for group in optimizer.param_groups:
        group["lr"] *= lr_factor
    optimizer.step()
    for group, lr in zip(optimizer.param_groups, learning_rates, strict=True):
        group["lr"] = lr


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


@dataclass
class _Outcome:
    """What the fit ends with: the final gain and parameters mapped to the user's units, the
    baselines and the warnings."""

    spec: FitSpec
    objective: _Objective
    module: LQRParameters
    scaling: Scaling
    identification: Identification
    training: list[Trajectory]
    validation: list[Trajectory]
    K_start: torch.Tensor
    K_cloned: torch.Tensor
    started_from: str
    shrink: float
    shortened: int
    rejected: int
    notes: list[str] = field(default_factory=list)  # warnings found while the result is made

    def result(
        self,
        history: list[IterationReport],
        truth: UncertainSystem | None,
        iterations: int,
        best_iteration: int | None,
        stopped: bool,
    ) -> FitOutcome:
        n = self.identification.A_hat.shape[0]
        to_user = self.scaling.to_user
        with torch.no_grad():
            K_internal = self.objective.gain().detach()
        held_out = self.validation or self.training
        with torch.no_grad():
            internal = {name: value.detach().clone() for name, value in self.module.values().items()}
            worst = self._worst_case(internal, K_internal)
            radius = float(spectral_radius(internal["A_bar"], internal["B_bar"], K_internal))
        baselines = self._baselines(internal, held_out)
        error = action_error(K_internal, held_out)
        K = to_user("K", K_internal, n)
        radius_user, radius_relative = _radii(internal, self.scaling, n)
        result = FitOutcome(
            K=K,
            parameters={name: to_user(name, value, n) for name, value in internal.items()},
            history=history,
            worst_case_cost=None if worst is None else self.scaling.cost_to_user(worst),
            spectral_radius=radius,
            validation_cost=validation_cost(K, truth) if truth is not None else None,
            iterations=iterations,
            best_iteration=best_iteration,
            stopped=stopped,
            identification=self._identification_in_user_units(),
            action_error=error,
            action_error_on="validation" if self.validation else "training",
            baselines=baselines,
            uncertainty_radius=radius_user,
            relative_uncertainty_radius=radius_relative,
            started_from=self.started_from,
            D_shrink_factor=self.shrink,
            steps_shortened=self.shortened,
            steps_rejected=self.rejected,
            warnings=[],
        )
        return dataclasses.replace(result, warnings=self._warnings(result, K_internal, iterations))

    def _worst_case(self, values: dict[str, torch.Tensor], K: torch.Tensor) -> float | None:
        """The robust layer's bound, or the certificate of K over the set D (internal units)."""
        if self.spec.layer == "robust":
            return float(self.module("robust").cost)
        if "D" not in values:
            return None
        v = values
        try:
            return float(worst_case_bound(v["A_bar"], v["B_bar"], K, v["Q"], v["R"], v["D"], v["sigma"]))
        except SolverError as error:  # the certificate is a report on the gain, not the fit
            self.notes.append(f"the certificate of the gain over D could not be computed ({error})")
            return None

    def _baselines(self, values: dict[str, torch.Tensor], held_out: list[Trajectory]) -> dict[str, Baseline]:
        n = self.identification.A_hat.shape[0]
        cloned = self.K_cloned
        try:
            identified = dare_lqr(
                self.identification.A_hat, self.identification.B_hat, values["Q"], values["R"]
            ).K
        except NotStabilizableError:
            identified = None
        return {
            "behaviour_cloning": Baseline(
                self.scaling.to_user("K", cloned, n), action_error(cloned, held_out)
            ),
            "identified_lqr": Baseline(
                None if identified is None else self.scaling.to_user("K", identified, n),
                None if identified is None else action_error(identified, held_out),
            ),
        }

    def _identification_in_user_units(self) -> Identification:
        i, n = self.identification, self.identification.A_hat.shape[0]
        to_user = self.scaling.to_user
        return dataclasses.replace(
            i,
            B_hat=to_user("B_bar", i.B_hat, n),
            sigma_hat=to_user("sigma", i.sigma_hat, n),
            D_hat=to_user("D", i.D_hat, n),
        )

    def _warnings(self, result: FitOutcome, K_internal: torch.Tensor, iterations: int) -> list[str]:
        i = self.identification
        k = i.D_hat.shape[0]
        warnings = list(self.notes)
        if not i.identifiable:
            start = (
                ""
                if self.started_from == "the given values"
                else f" the fit started from {self.started_from} (among the models the data allow), and"
            )
            warnings.append(
                f"the demonstrations do not identify [A, B]: the regressor [x; u] has rank {i.rank} of"
                f" {k}: some direction of [x; u] is never excited (actions that are an exact linear"
                " function of the states, a state that never varies, or fewer steps than n + m);"
                f"{start} D_hat is regularised along the directions the data do not excite"
            )
        if self.shrink > 1:
            warnings.append(
                f"no gain is robustly stabilising over the data's {i.confidence:.0%} confidence set:"
                f" D was multiplied by {self.shrink:g} before the fit, so the set is smaller than the"
                " data support"
            )
        baselines = [b.action_error for b in result.baselines.values() if b.action_error is not None]
        if baselines and result.action_error > (1 + BASELINE_MARGIN) * max(baselines):
            named = ", ".join(
                f"{name.replace('_', ' ')} {b.action_error:.4g}"
                for name, b in result.baselines.items()
                if b.action_error is not None
            )
            warnings.append(
                f"the learned gain's {result.action_error_on} action error ({result.action_error:.4g})"
                f" is worse than every baseline's ({named})"
            )
        identified_radius = float(spectral_radius(i.A_hat, i.B_hat, K_internal))
        if not identified_radius < 1:
            warnings.append(
                "the learned gain destabilises the model identified from the demonstrations"
                f" (closed-loop spectral radius {identified_radius:.4g})"
            )
        if not result.spectral_radius < 1:
            warnings.append(
                "the learned gain destabilises the fit's own model [A_bar, B_bar]"
                f" (closed-loop spectral radius {result.spectral_radius:.4g})"
            )
        if result.worst_case_cost == float("inf"):
            warnings.append(
                "the gain has no certificate over the set D (the identified confidence set unless D"
                " was given or learned): some model in it may not be stabilised by the gain"
            )
        moved = float((K_internal - self.K_start).norm())
        if iterations > 0 and moved <= UNMOVED_TOLERANCE * max(float(self.K_start.norm()), 1e-300):
            judged = "validation" if self.validation else "training"
            warnings.append(
                f"the gain is the initial one (from {self.started_from}): none of the {iterations} iterations"
                f" lowered the {judged} loss ({self.rejected} steps rejected)"
            )
        return warnings


def _radii(values: dict[str, torch.Tensor], scaling: Scaling, n: int) -> tuple[float | None, float | None]:
    """The set's largest deviation |[A, B] - [A_bar, B_bar]|_2 = lambda_min(D)^(-1/2), in user
    units, and in internal units relative to |[A_bar, B_bar]|_2."""
    if "D" not in values:
        return None, None
    internal = float(torch.linalg.eigvalsh(values["D"])[0].rsqrt())
    user = float(torch.linalg.eigvalsh(scaling.to_user("D", values["D"], n))[0].rsqrt())
    nominal = float(torch.linalg.matrix_norm(torch.cat([values["A_bar"], values["B_bar"]], -1), ord=2))
    return user, internal / nominal
