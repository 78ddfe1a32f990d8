"""What a fit ends with: its `FitOutcome` in the user's units, with the history of
`IterationReport`s, its `FitWarning`s, and `Robustness`: every candidate gain (the learned one,
behaviour cloning by least squares, the identified model's LQR gain, the evaluation set's robust
gain, the expert's with ground truth) judged on the evaluation set, and the one recommended.

`FinalState` is the fit at its end (the best iterate's parameters loaded); `FinalState.outcome`
maps it to the user's units (`fit_warnings` then adds what the user must know about the gain).
"""

import contextlib
import dataclasses
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import torch

from robustlqr.assessment import spectral_radius, worst_case_bound
from robustlqr.errors import RobustLQRError, SolverError
from robustlqr.imitation.actions import action_error
from robustlqr.imitation.candidates import (
    Candidate,
    Robustness,
    SetRobustGain,
    compare,
    recommend,
    set_robust_gain,
)
from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.detectors import DataChecks
from robustlqr.imitation.evaluation_set import EvaluationSet, evaluation_set
from robustlqr.imitation.expert import UncertainSystem, validation_cost, validation_costs
from robustlqr.imitation.identify import Identification
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import FitSpec, preparation_key
from robustlqr.layers import dare_lqr
from robustlqr.params import LQRParameters


class WarningCode(StrEnum):
    """The stable codes of a fit's warnings (docs/fitting.md lists what each means)."""

    NOT_IDENTIFIABLE = "not_identifiable"
    CONFIDENCE_SET_SHRUNK = "confidence_set_shrunk"
    WORSE_THAN_CANDIDATE = "worse_than_candidate"
    DESTABILISES_IDENTIFIED_MODEL = "destabilises_identified_model"
    DESTABILISES_OWN_MODEL = "destabilises_own_model"
    NO_CERTIFICATE_OVER_FIT_SET = "no_certificate_over_fit_set"
    CERTIFICATE_FAILED = "certificate_failed"
    GAIN_UNMOVED = "gain_unmoved"
    DIVERGED = "diverged"
    NOT_CONVERGED = "not_converged"
    SATURATED_ACTIONS = "saturated_actions"
    DELAYED_EXPERT = "delayed_expert"
    NOISY_STATES = "noisy_states"


@dataclass(frozen=True)
class FitWarning:
    """What the user must know about a fit's gain: a stable `code` and a message with figures."""

    code: WarningCode
    message: str

    def as_dict(self) -> dict[str, str]:
        return {"code": self.code.value, "message": self.message}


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
class Backoff:
    """A divergence the fit recovered from: at `iteration` the held-out loss was `loss`, past
    DIVERGENCE_FACTOR times the best so far (`best_loss`, at `best_iteration`); the fit went back
    to that iterate and went on with learning rate `lr` (half the one before)."""

    iteration: int
    loss: float
    best_loss: float
    best_iteration: int
    lr: float

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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
    was taken again smaller, and those whose step was given up. `backoffs`: the divergences the
    fit went back from, with half the learning rate. `data_checks`: what the detectors found on
    the demonstrations (clipped actions, a late expert, noisy states). `robustness`: every
    candidate gain on the evaluation set, and the recommended one. `warnings`: what the user
    must know about the gain (empty: nothing)."""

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
    backoffs: list[Backoff]
    data_checks: DataChecks
    robustness: Robustness
    warnings: list[FitWarning]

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
            "backoffs": [b.as_dict() for b in self.backoffs],
            "data_checks": self.data_checks.as_dict(),
            "best_iteration": self.best_iteration,
            "robustness": self.robustness.as_dict(),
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
            "warnings": [w.as_dict() for w in self.warnings],
            **self.diagnostics(),
        }


@dataclass(frozen=True)
class _OtherCandidates:
    """The candidates other than the learned gain, and the part of the set the robust one is
    certified on (None: all of it)."""

    candidates: list[Candidate]
    part: float | None
    part_confidence: float | None


Judging = tuple[EvaluationSet, tuple[torch.Tensor, torch.Tensor, torch.Tensor], list[Trajectory], int]
"""`FinalState.judging`: the evaluation set, the cost weights, the held-out data, the draws' seed."""


@dataclass
class Judged:
    """What the outcomes of fits on the same demonstrations (a group's) judge once: the
    candidates other than the learned gain, by `FinalState.sharing_key`, the set's robust gain
    by the set and the weights; and, where
    `judge_together` judged the gains of fits that ended together stacked, each learned gain's
    candidate figures (by sharing key and gain), validation cost (by gain) and certificate over
    its fit's set D (`_certificate_key`)."""

    others: dict[Hashable, _OtherCandidates] = field(default_factory=dict)
    robust_gains: dict[Hashable, SetRobustGain] = field(default_factory=dict)
    learned: dict[Hashable, Candidate] = field(default_factory=dict)
    validation_costs: dict[bytes, float] = field(default_factory=dict)
    worst_cases: dict[Hashable, float] = field(default_factory=dict)
    judgings: dict[Hashable, "Judging"] = field(default_factory=dict)


def judge_together(finals: Sequence["FinalState"], truth: UncertainSystem | None, judged: Judged) -> None:
    """The learned gains of `finals` judged stacked, into `judged`: their validation costs on
    `truth`, and the candidate figures of those whose fits share a key (each as it would be
    alone, to rounding), for `FinalState.outcome` to take instead of judging each alone."""
    certified = [final for final in finals if final.certifies_over_its_D()]
    if certified:
        with contextlib.suppress(SolverError):  # then each meets its own error (a warning)
            values = [final.internal_values() for final in certified]
            A_bar, B_bar, Q, R, D, sigma = (
                torch.stack([v[name] for v in values]) for name in ("A_bar", "B_bar", "Q", "R", "D", "sigma")
            )
            K = torch.stack([final.K.detach() for final in certified])
            bounds = worst_case_bound(A_bar, B_bar, K, Q, R, D, sigma)
            for final, v, bound in zip(certified, values, bounds.tolist(), strict=True):
                judged.worst_cases[_certificate_key(v, final.K)] = bound
    if truth is not None:
        user_gains = [final.user_gain() for final in finals]
        costs = validation_costs(torch.stack(user_gains), truth)
        judged.validation_costs.update(zip(map(_gain_key, user_gains), costs, strict=True))
    sharing: dict[Hashable, list[FinalState]] = {}
    for final in finals:
        sharing.setdefault(final.sharing_key(), []).append(final)
    for key, members in sharing.items():
        first = members[0]
        evaluation, costs_weights, held_out, seed = first.judging(judged)
        gains = {str(i): final.K for i, final in enumerate(members)}
        samples = first.spec.robustness.samples
        judged_members = compare(
            gains, {}, held_out, evaluation, costs_weights, first.scaling, samples, seed, truth
        )
        for final, candidate in zip(members, judged_members, strict=True):
            judged.learned[(key, _gain_key(final.K))] = dataclasses.replace(candidate, name="learned")


def _gain_key(K: torch.Tensor) -> bytes:
    return K.detach().numpy().tobytes()


def _certificate_key(values: dict[str, torch.Tensor], K: torch.Tensor) -> Hashable:
    """What the certificate of K over a fit's set D depends on."""
    named = ("A_bar", "B_bar", "Q", "R", "D", "sigma")
    return (_gain_key(K), *(values[name].numpy().tobytes() for name in named))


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
    backoffs: list[Backoff]
    checks: DataChecks
    robust_bound: float | None  # the robust layer's bound at these parameters (internal units)

    def outcome(
        self,
        history: list[IterationReport],
        truth: UncertainSystem | None,
        iterations: int,
        best_iteration: int | None,
        stopped: bool,
        shared: Judged | None = None,
    ) -> FitOutcome:
        """The outcome; its warnings are only those met on the way (a certificate that could
        not be computed). `shared`: what other fits of a group judged (`Judged`)."""
        n = self.identification.A_hat.shape[0]
        to_user = self.scaling.to_user
        K_internal = self.K
        held_out = self.validation or self.training
        with torch.no_grad():
            internal = self.internal_values()
            worst, notes = self._worst_case(internal, K_internal, shared)
            radius = float(spectral_radius(internal["A_bar"], internal["B_bar"], K_internal))
        robustness = self._robustness(truth, shared)
        baselines = {
            name: Baseline(robustness.candidate(name).K, robustness.candidate(name).action_error)
            for name in ("behaviour_cloning", "identified_lqr")
        }
        error = action_error(K_internal, held_out)
        K = to_user("K", K_internal, n)
        radius_user, radius_relative = _radii(internal, self.scaling, n)
        return FitOutcome(
            K=K,
            parameters={name: to_user(name, value, n) for name, value in internal.items()},
            history=history,
            worst_case_cost=None if worst is None else self.scaling.cost_to_user(worst),
            spectral_radius=radius,
            validation_cost=self._validation_cost(K, truth, shared),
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
            backoffs=self.backoffs,
            data_checks=self.checks,
            robustness=robustness,
            warnings=notes,
        )

    def user_gain(self) -> torch.Tensor:
        return self.scaling.to_user("K", self.K, self.identification.A_hat.shape[0])

    def _validation_cost(
        self, K: torch.Tensor, truth: UncertainSystem | None, shared: Judged | None
    ) -> float | None:
        if truth is None:
            return None
        if shared is not None and (cost := shared.validation_costs.get(_gain_key(K))) is not None:
            return cost
        return validation_cost(K, truth)

    def internal_values(self) -> dict[str, torch.Tensor]:
        """The parameters' values at the end, in internal units, apart from the module."""
        with torch.no_grad():
            return {name: value.detach().clone() for name, value in self.module.values().items()}

    def certifies_over_its_D(self) -> bool:
        """Whether the outcome's worst case is the certificate of K over the fit's D (the robust
        layer gives its own bound; without a D there is none)."""
        return self.spec.layer != "robust" and "D" in self.module.parameters_by_name

    def _worst_case(
        self, values: dict[str, torch.Tensor], K: torch.Tensor, shared: Judged | None
    ) -> tuple[float | None, list[FitWarning]]:
        """The robust layer's bound (as the layer gave it at these parameters: solved again from a
        cold start it can fail where the warm-started solve did not), or the certificate of K over
        the set D (internal units; `shared`'s where `judge_together` made it); and a warning where
        that certificate could not be computed."""
        v = values
        if self.spec.layer == "robust":
            return self.robust_bound, []
        if not self.certifies_over_its_D():
            return None, []
        if shared is not None and (bound := shared.worst_cases.get(_certificate_key(v, K))) is not None:
            return bound, []
        try:
            return float(worst_case_bound(v["A_bar"], v["B_bar"], K, v["Q"], v["R"], v["D"], v["sigma"])), []
        except SolverError as error:  # the certificate is a report on the gain, not the fit
            message = f"the certificate of the gain over the fit's set D could not be computed ({error})"
            return None, [FitWarning(WarningCode.CERTIFICATE_FAILED, message)]

    def _robustness(self, truth: UncertainSystem | None, shared: Judged | None) -> Robustness:
        """Every candidate gain judged on the evaluation set (`candidates`), and the one
        recommended. All but the learned gain depend only on the data's split and checks, the
        set and the cost weights: fits of a group that agree on those (`sharing_key`) judge them
        once (`shared`)."""
        asked = self.spec.robustness
        evaluation, costs, held_out, seed = self.judging(shared)
        key = self.sharing_key()
        others = shared.others.get(key) if shared is not None else None
        if others is None:
            others = self._other_candidates(evaluation, *costs, held_out, truth, seed, shared)
            if shared is not None:
                shared.others[key] = others
        learned = shared.learned.get((key, _gain_key(self.K))) if shared is not None else None
        if learned is None:
            (learned,) = compare(
                {"learned": self.K}, {}, held_out, evaluation, costs, self.scaling, asked.samples, seed, truth
            )
        candidates = [learned, *others.candidates]
        distrusted: set[str] = set()
        if self.checks.model_biased:  # the identified model, and a set made around it
            distrusted = {"identified_lqr"} | ({"set_robust"} if evaluation.kind != "ellipsoid" else set())
        in_sample = not self.validation
        recommended, reason = recommend(candidates, asked.objective, asked.samples, distrusted, in_sample)
        return Robustness(
            set=evaluation.as_dict(self.scaling),
            candidates=candidates,
            recommended=recommended,
            recommendation_reason=reason,
            samples=asked.samples,
            objective=asked.objective,
            left_out=sorted(distrusted),
            largest_certifiable_radius=others.part,
            largest_certifiable_confidence=others.part_confidence,
        )

    def judging(self, shared: "Judged | None" = None) -> "Judging":
        """What the candidates are judged on: the evaluation set, the cost weights (Q, R, sigma),
        the held-out demonstrations and the seed of the draws from the set (internal units);
        `shared`'s where another fit with the same `sharing_key` made it."""
        key = self.sharing_key()
        if shared is not None and (made := shared.judgings.get(key)) is not None:
            return made
        values = self.module.values()
        costs = (values["Q"].detach(), values["R"].detach(), values["sigma"].detach())
        evaluation = evaluation_set(self.spec.robustness.set, self.identification, self.scaling)
        seed = self.spec.seed + 2  # the draws from the set: the same for every candidate
        judging = evaluation, costs, self.validation or self.training, seed
        if shared is not None:
            shared.judgings[key] = judging
        return judging

    def sharing_key(self) -> Hashable:
        """What the candidates other than the learned gain depend on, beside the data: the
        prepared data (`preparation_key`), the evaluation set, its draws and the cost weights."""
        values = self.module.values()
        weights = tuple(values[name].detach().numpy().tobytes() for name in ("Q", "R", "sigma"))
        return (preparation_key(self.spec), self.spec.robustness.model_dump_json(), weights)

    def _other_candidates(
        self,
        evaluation: EvaluationSet,
        Q: torch.Tensor,
        R: torch.Tensor,
        sigma: torch.Tensor,
        held_out: list[Trajectory],
        truth: UncertainSystem | None,
        seed: int,
        shared: "Judged | None",
    ) -> "_OtherCandidates":
        identification = self.identification
        notes: dict[str, str] = {}
        try:
            identified: torch.Tensor | None = dare_lqr(identification.A_hat, identification.B_hat, Q, R).K
        except RobustLQRError as error:  # not stabilisable, or a Riccati solve that failed
            identified = None
            notes["identified_lqr"] = f"no LQR gain for the identified model: {error}"
        # The set's robust gain depends on the set and the weights only, not on the draws.
        key = tuple(
            t.detach().numpy().tobytes()
            for t in (evaluation.A_bar, evaluation.B_bar, evaluation.D, Q, R, sigma)
        )
        robust = shared.robust_gains.get(key) if shared is not None else None
        if robust is None:
            robust = set_robust_gain(evaluation, Q, R, sigma)
            if shared is not None:
                shared.robust_gains[key] = robust
        # The part of the set the robust gain is certified on, when it is not the whole set.
        part = robust.radius if robust.radius is not None and robust.radius < 1 else None
        part_confidence = evaluation.scaled(part).confidence if part is not None else None
        if robust.error is not None:
            notes["set_robust"] = robust.error
        elif part is not None:
            named = "" if part_confidence is None else f" (the {part_confidence:.4g} confidence set)"
            notes["set_robust"] = (
                f"no gain is certifiable on the whole set: the robust gain of the set with {part:.3g} of"
                f" its radius{named}"
            )
        gains = {"behaviour_cloning": self.K_cloned, "identified_lqr": identified, "set_robust": robust.K}
        if truth is not None and truth.K is not None:
            n = identification.A_hat.shape[0]
            gains["expert"] = self.scaling.to_internal("K", truth.K, n)
        samples = self.spec.robustness.samples
        candidates = compare(
            gains, notes, held_out, evaluation, (Q, R, sigma), self.scaling, samples, seed, truth
        )
        return _OtherCandidates(candidates, part, part_confidence)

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
