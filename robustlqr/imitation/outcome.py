"""What a fit ends with: its `FitOutcome` in the user's units, with the history of
`IterationReport`s, and the two baselines the learned gain is compared with (behaviour cloning
by least squares, and the LQR gain of the identified model), each by its `action_error`.

`FinalState` is the fit at its end (the best iterate's parameters loaded); `FinalState.outcome`
maps it to the user's units (`fit_warnings` then adds what the user must know about the gain).
"""

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import torch

from robustlqr.assessment import spectral_radius, worst_case_bound
from robustlqr.errors import NotStabilizableError, SolverError
from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.expert import UncertainSystem, validation_cost
from robustlqr.imitation.identify import Identification, regression
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import FitSpec
from robustlqr.layers import dare_lqr, robust_lqr
from robustlqr.params import LQRParameters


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


@dataclass(frozen=True)
class FinalState:
    """The fit at its end, in internal units: the policy's gain K at the module's parameters
    (the best iterate's, loaded), the behaviour-cloned gain, and what the fit knows about how it
    started and went. `outcome` maps it to the user's units, with the baselines."""

    spec: FitSpec
    K: torch.Tensor
    module: LQRParameters
    scaling: Scaling
    identification: Identification
    training: list[Trajectory]
    validation: list[Trajectory]
    K_cloned: torch.Tensor
    started_from: str
    shrink: float
    shortened: int
    rejected: int

    def outcome(
        self,
        history: list[IterationReport],
        truth: UncertainSystem | None,
        iterations: int,
        best_iteration: int | None,
        stopped: bool,
    ) -> FitOutcome:
        """The outcome; its warnings are only those met on the way (a certificate that could
        not be computed)."""
        n = self.identification.A_hat.shape[0]
        to_user = self.scaling.to_user
        K_internal = self.K
        held_out = self.validation or self.training
        with torch.no_grad():
            internal = {name: value.detach().clone() for name, value in self.module.values().items()}
            worst, notes = self._worst_case(internal, K_internal)
            radius = float(spectral_radius(internal["A_bar"], internal["B_bar"], K_internal))
        baselines = self._baselines(internal, held_out)
        error = action_error(K_internal, held_out)
        K = to_user("K", K_internal, n)
        radius_user, radius_relative = _radii(internal, self.scaling, n)
        return FitOutcome(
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
            warnings=notes,
        )

    def _worst_case(self, values: dict[str, torch.Tensor], K: torch.Tensor) -> tuple[float | None, list[str]]:
        """The robust layer's bound (solved from a cold start), or the certificate of K over the
        set D (internal units); and a warning where that certificate could not be computed."""
        v = values
        if self.spec.layer == "robust":
            return float(robust_lqr(v["A_bar"], v["B_bar"], v["Q"], v["R"], v["D"], v["sigma"]).cost), []
        if "D" not in values:
            return None, []
        try:
            return float(worst_case_bound(v["A_bar"], v["B_bar"], K, v["Q"], v["R"], v["D"], v["sigma"])), []
        except SolverError as error:  # the certificate is a report on the gain, not the fit
            return None, [f"the certificate of the gain over D could not be computed ({error})"]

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


def _radii(values: dict[str, torch.Tensor], scaling: Scaling, n: int) -> tuple[float | None, float | None]:
    """The set's largest deviation |[A, B] - [A_bar, B_bar]|_2 = lambda_min(D)^(-1/2), in user
    units, and in internal units relative to |[A_bar, B_bar]|_2."""
    if "D" not in values:
        return None, None
    internal = float(torch.linalg.eigvalsh(values["D"])[0].rsqrt())
    user = float(torch.linalg.eigvalsh(scaling.to_user("D", values["D"], n))[0].rsqrt())
    nominal = float(torch.linalg.matrix_norm(torch.cat([values["A_bar"], values["B_bar"]], -1), ord=2))
    return user, internal / nominal
