"""Fit a controller to demonstrations through a differentiable LQR layer.

    result = fit(spec, trajectories, ground_truth=None, callback=None)

Per iteration: the layer turns the current parameters into gains, the loss compares them with
a minibatch of demonstrations, backward, one optimizer step, and a report to the callback (which
may stop the fit). A step whose next parameters make the layer fail (an infeasible SDP, a
non-finite loss) is taken again from the previous parameters with half the learning rate, up to
`spec.max_step_retries` times; then the fit fails with `FitError` carrying the layer's message.
Parameters are never left NaN. The same spec, data and seed give the same result.
"""

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from robustlqr.errors import RobustLQRError
from robustlqr.evaluate import spectral_radius, worst_case_bound
from robustlqr.imitation.data import Batch, check_demonstrations, split
from robustlqr.imitation.expert import UncertainSystem, validation_cost
from robustlqr.imitation.losses import action_loss, trajectory_loss
from robustlqr.imitation.spec import FitSpec
from robustlqr.params import LQRParameters

F64 = torch.float64
INITIAL_D_SCALE = 50.0
INITIAL_SIGMA = 0.1
INITIAL_SPECTRAL_RADIUS = 0.8


class FitError(RobustLQRError):
    """The fit could not go on (the layer failed at the start, or again after the retries)."""


@dataclass(frozen=True)
class IterationReport:
    """What the callback hears after each iteration (losses at the iteration's parameters)."""

    iteration: int
    total: int
    train_loss: float
    validation_loss: float | None
    model_losses: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "iteration": self.iteration,
            "total": self.total,
            "train_loss": self.train_loss,
            "validation_loss": self.validation_loss,
            "model_losses": self.model_losses,
        }


@dataclass(frozen=True)
class FitResult:
    """The learned gain K (u = K x; a plan's first gain for the finite-horizon layer), every
    parameter's final value, the history, and how the gain behaves: `worst_case_cost` (the
    robust layer's bound, or for another layer the certificate of its gain over the learned or
    known set, when there is a D; +inf if none exists), the nominal closed loop's spectral
    radius, and `validation_cost` on the true system when one is given."""

    K: torch.Tensor
    parameters: dict[str, torch.Tensor]
    history: list[IterationReport]
    worst_case_cost: float | None
    spectral_radius: float
    validation_cost: float | None
    iterations: int
    stopped: bool

    def as_dict(self) -> dict:
        return {
            "K": self.K.tolist(),
            "parameters": {k: v.tolist() for k, v in self.parameters.items()},
            "history": [h.as_dict() for h in self.history],
            "worst_case_cost": self.worst_case_cost,
            "spectral_radius": self.spectral_radius,
            "validation_cost": self.validation_cost,
            "iterations": self.iterations,
            "stopped": self.stopped,
        }


Callback = Callable[[IterationReport], bool | None]


def initial_values(spec: FitSpec, given: dict[str, torch.Tensor], n: int, m: int) -> dict[str, torch.Tensor]:
    """Known values, given initial values, and for the rest of the learned ones a seeded
    random start: A_bar Gaussian scaled to spectral radius 0.8 (stable), B_bar Gaussian / sqrt(n),
    D = 50 I, sigma = 0.1; Q = R = I where neither known nor learned."""
    g = torch.Generator().manual_seed(spec.seed)
    A = torch.randn(n, n, dtype=F64, generator=g)
    defaults = {
        "A_bar": INITIAL_SPECTRAL_RADIUS * A / torch.linalg.eigvals(A).abs().max(),
        "B_bar": torch.randn(n, m, dtype=F64, generator=g) / math.sqrt(n),
        "Q": torch.eye(n, dtype=F64),
        "R": torch.eye(m, dtype=F64),
        "D": INITIAL_D_SCALE * torch.eye(n + m, dtype=F64),
        "sigma": torch.tensor(INITIAL_SIGMA, dtype=F64),
    }
    values = {}
    for name, default in defaults.items():
        if name in given:
            values[name] = given[name]
        elif name in spec.learn or name in ("A_bar", "B_bar", "Q", "R"):
            values[name] = default
    return values


def _optimizer(spec: FitSpec, parameters) -> torch.optim.Optimizer:
    o = spec.optimizer
    if o.name == "rmsprop":
        return torch.optim.RMSprop(parameters, lr=o.lr, momentum=o.momentum)
    if o.name == "adam":
        return torch.optim.Adam(parameters, lr=o.lr)
    return torch.optim.SGD(parameters, lr=o.lr, momentum=o.momentum)


class _Objective:
    """Gains from the module's current parameters, and the loss on a batch."""

    def __init__(self, spec: FitSpec, module: LQRParameters, longest: int):
        self.spec, self.module = spec, module
        self.horizon = spec.horizon or longest

    def gains(self) -> torch.Tensor:
        if self.spec.layer == "finite_horizon":
            n = self.module.values()["A_bar"].shape[0]
            return self.module("finite_horizon", x0=torch.zeros(n, dtype=F64), horizon=self.horizon).K
        return self.module(self.spec.layer).K

    def loss(self, gains: torch.Tensor, batch: Batch) -> torch.Tensor:
        if self.spec.loss == "action":
            return action_loss(gains, batch)
        v = self.module.values()
        return trajectory_loss(v["A_bar"], v["B_bar"], gains, batch)


def _model_losses(values: dict[str, torch.Tensor], truth: UncertainSystem | None, K: torch.Tensor) -> dict:
    """Relative Frobenius distances of A_bar, B_bar, D and K to the truth."""
    if truth is None:
        return {}
    pairs = {"A_bar": truth.A_bar, "B_bar": truth.B_bar, "D": truth.D}
    if truth.K is not None:
        pairs["K"] = truth.K
    current = values | {"K": K}
    return {
        name: float((current[name].detach() - target).norm() / target.norm())
        for name, target in pairs.items()
        if name in current
    }


def fit(
    spec: FitSpec,
    trajectories,
    ground_truth: UncertainSystem | None = None,
    callback: Callback | None = None,
) -> FitResult:
    trajectories, n, m = check_demonstrations(trajectories)
    given = spec.check_dimensions(n, m)
    module = LQRParameters(
        **initial_values(spec, given, n, m), learn=spec.learn, D_structure=spec.D_structure
    )
    training, validation = split(trajectories, spec.validation_fraction, spec.seed)
    validation_batch = Batch.of(validation) if validation else None
    objective = _Objective(spec, module, max(t.length for t in trajectories))
    parameters = list(module.parameters())
    optimizer = _optimizer(spec, parameters) if parameters else None
    sampler = torch.Generator().manual_seed(spec.seed + 1)
    history: list[IterationReport] = []
    previous = None  # (module state, optimizer state, gradients) before the last step
    stopped = False

    iterations = spec.iterations if parameters else 0
    iteration = 0
    while iteration < iterations:
        chosen = torch.randperm(len(training), generator=sampler)[: spec.batch_size].tolist()
        batch = Batch.of([training[i] for i in chosen])
        for attempt in range(spec.max_step_retries + 1):
            try:
                optimizer.zero_grad()
                gains = objective.gains()
                loss = objective.loss(gains, batch)
                _require_finite(loss, "training loss")
                loss.backward()
                for p in parameters:
                    if p.grad is not None:
                        _require_finite(p.grad, "gradient")
                break
            except (RobustLQRError, torch.linalg.LinAlgError) as error:
                if previous is None or attempt == spec.max_step_retries:
                    raise FitError(
                        f"iteration {iteration + 1}: {error}"
                        + (f" (after {attempt} retries with smaller steps)" if previous else "")
                    ) from error
                _retake_previous_step(module, optimizer, previous, lr_factor=0.5 ** (attempt + 1))
        with torch.no_grad():
            validation_loss = float(objective.loss(gains, validation_batch)) if validation_batch else None
        K = gains if gains.ndim == 2 else gains[0]
        report = IterationReport(
            iteration=iteration + 1,
            total=iterations,
            train_loss=float(loss.detach()),
            validation_loss=validation_loss,
            model_losses=_model_losses(module.values(), ground_truth, K),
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

    return _result(spec, objective, module, previous, history, ground_truth, iteration, stopped)


def _require_finite(tensor: torch.Tensor, what: str) -> None:
    if not bool(torch.isfinite(tensor).all()):
        raise FitError(
            f"the {what} is not finite: the demonstrations or the learned model's rollouts overflow"
            " float64 (demonstrations that diverge cannot be imitated by a stabilising gain)"
        )


def _retake_previous_step(module, optimizer, previous, lr_factor: float) -> None:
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


def _final_gains(objective, module, previous) -> torch.Tensor:
    """Gains at the final parameters; if the layer fails there, at the last good ones."""
    with torch.no_grad():
        try:
            return objective.gains()
        except RobustLQRError:
            if previous is None:
                raise
            module.load_state_dict(previous[0])
            return objective.gains()


def _result(spec, objective, module, previous, history, truth, iterations, stopped) -> FitResult:
    gains = _final_gains(objective, module, previous)
    K = (gains if gains.ndim == 2 else gains[0]).detach()
    with torch.no_grad():
        values = {name: value.detach().clone() for name, value in module.values().items()}
        if spec.layer == "robust":
            worst = float(module("robust").cost)
        elif "D" in values and ("sigma" in spec.learn or "sigma" in spec.known):
            worst = float(
                worst_case_bound(
                    values["A_bar"],
                    values["B_bar"],
                    K,
                    values["Q"],
                    values["R"],
                    values["D"],
                    values["sigma"],
                )
            )
        else:
            worst = None
        radius = float(spectral_radius(values["A_bar"], values["B_bar"], K))
    return FitResult(
        K=K,
        parameters=values,
        history=history,
        worst_case_cost=worst,
        spectral_radius=radius,
        validation_cost=validation_cost(K, truth) if truth is not None else None,
        iterations=iterations,
        stopped=stopped,
    )
