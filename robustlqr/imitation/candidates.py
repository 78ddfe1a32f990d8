"""Every gain a fit could hand over, judged on one set and one sample, and the one to deploy.

`compare` takes the candidate gains (the learned one, behaviour cloning, the identified model's
LQR gain, the set's own robust gain, the expert's when the truth is known) and gives each the
same figures: the held-out action error, the certificate over the evaluation set (a bound on the
stationary cost for every model of the set, or why there is none), the fraction of models drawn
from the set it stabilises and the quantiles of its cost there (the same draws for all), and with
ground truth its cost on the true system. `recommend` applies the rule of docs/fitting.md.
"""

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, cast

import torch

from robustlqr.assessment import stationary_cost, worst_case_bound
from robustlqr.errors import RobustLQRError, SolverError
from robustlqr.imitation.actions import action_error
from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.evaluation_set import (
    HALVINGS,
    EvaluationSet,
    largest_solvable_radius,
    robust_solvable,
)
from robustlqr.imitation.expert import UncertainSystem
from robustlqr.imitation.phases import phase
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import Objective
from robustlqr.layers import robust_lqr

# Action errors this close (relative) are a tie: they differ by the demonstrations' noise.
ACTION_ERROR_MARGIN = 0.10
# The recommendation's order among candidates equal on every figure: the most specific first.
PREFERENCE = ("learned", "set_robust", "behaviour_cloning", "identified_lqr")
# Costs this close (relative) are equal for the recommendation.
TIE_TOLERANCE = 0.01
QUANTILES = {"p50": 0.5, "p90": 0.9, "max": 1.0}
CERTIFIABLE_REFINEMENTS = 3


@dataclass(frozen=True)
class Candidate:
    """One gain's figures, in the user's units. Costs are stationary (average per step) under
    the fit's Q, R and sigma; a cost quantile is None where the models at that quantile are not
    stabilised (the cost is infinite). `note`: how the gain was made, where it matters."""

    name: str
    K: torch.Tensor | None
    action_error: float | None
    certified_worst_case_cost: float | None
    certificate_error: str | None
    stable_fraction: float | None
    cost_quantiles: dict[str, float | None] | None
    true_cost: float | None = None
    true_stable: bool | None = None
    note: str | None = None

    @property
    def certified(self) -> bool:
        return self.certified_worst_case_cost is not None

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "K": None if self.K is None else self.K.tolist(),
            "action_error": self.action_error,
            "certified_worst_case_cost": self.certified_worst_case_cost,
            "certificate_error": self.certificate_error,
            "stable_fraction": self.stable_fraction,
            "cost_quantiles": self.cost_quantiles,
            "true_cost": self.true_cost,
            "true_stable": self.true_stable,
            "note": self.note,
        }


@dataclass(frozen=True)
class Robustness:
    """The evaluation set (as a dict, user units), the candidates, the recommended one and why,
    and the candidates `left_out` of the recommendation (made from a model found biased).
    `largest_certifiable_radius`: when no gain is certifiable on the set, the largest fraction of
    its radius on which the set's robust gain is (and for a confidence set, its confidence)."""

    set: dict[str, Any]
    candidates: list[Candidate]
    recommended: str
    recommendation_reason: str
    samples: int
    objective: Objective
    left_out: list[str]
    largest_certifiable_radius: float | None = None
    largest_certifiable_confidence: float | None = None

    def candidate(self, name: str) -> Candidate:
        return next(c for c in self.candidates if c.name == name)

    def as_dict(self) -> dict[str, Any]:
        return {
            "set": self.set,
            "samples": self.samples,
            "objective": self.objective,
            "candidates": [c.as_dict() for c in self.candidates],
            "recommended": self.recommended,
            "recommendation_reason": self.recommendation_reason,
            "left_out": self.left_out,
            "largest_certifiable_radius": self.largest_certifiable_radius,
            "largest_certifiable_confidence": self.largest_certifiable_confidence,
        }


@dataclass(frozen=True)
class SetRobustGain:
    """The robust layer's gain for the set's centre and D, or for the largest part of the set
    that has one (`radius` < 1), or none."""

    K: torch.Tensor | None
    radius: float | None
    error: str | None


def set_robust_gain(
    evaluation: EvaluationSet, Q: torch.Tensor, R: torch.Tensor, sigma: torch.Tensor
) -> SetRobustGain:
    """robust_lqr on the set; where it is infeasible, its gain on the largest part of the set
    (D / r^2, `largest_solvable_radius` to within 9 %, `robust_solvable`) that has one."""

    def solvable(radius: float) -> bool:
        phase(f"judging candidates: the set's robust gain at radius {radius:.3g}")
        part = evaluation.scaled(radius)
        return robust_solvable(part.A_bar, part.B_bar, Q, R, part.D, sigma)

    radius = largest_solvable_radius(solvable, refinements=CERTIFIABLE_REFINEMENTS)
    if radius is None:
        why = f"no gain is certifiable even on the set with 1/{2**HALVINGS} of its radius"
        return SetRobustGain(None, None, why)
    part = evaluation.scaled(radius)
    try:
        with torch.no_grad():
            K = robust_lqr(part.A_bar, part.B_bar, Q, R, part.D, sigma).K
    except RobustLQRError as error:  # the SDP said feasible: an edge Newton and the SDP both missed
        return SetRobustGain(None, None, f"the set's robust gain could not be computed: {error}")
    return SetRobustGain(K, radius, None)


def compare(
    gains: Mapping[str, torch.Tensor | None],
    notes: Mapping[str, str],
    held_out: list[Trajectory],
    evaluation: EvaluationSet,
    costs: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    scaling: Scaling,
    samples: int,
    seed: int,
    truth: UncertainSystem | None,
) -> list[Candidate]:
    """The candidates' figures. `gains` and (Q, R, sigma) = `costs` in internal units; a gain
    None is a candidate the data have none for (its `notes` entry says why). The gains are
    judged together, stacked: the figures of each are the ones it gets alone."""
    n = evaluation.A_bar.shape[0]
    Q, R, sigma = costs
    generator = torch.Generator().manual_seed(seed)
    A, B = evaluation.sample(samples, generator)
    given = [name for name, K in gains.items() if K is not None]
    if given:
        stacked = torch.stack([cast(torch.Tensor, gains[name]) for name in given])
        phase(f"judging candidates: the certificates of {len(given)} gains")
        certificates = dict(zip(given, _certificates(evaluation, stacked, Q, R, sigma, scaling), strict=True))
        phase(f"judging candidates: {len(given)} gains on {samples} models drawn from the set")
        sampled = dict(zip(given, stationary_cost(A, B, stacked[:, None], Q, R, sigma), strict=True))
        users = dict(zip(given, scaling.to_user("K", stacked, n), strict=True))
        on_truth = dict(zip(given, _on_truth(scaling.to_user("K", stacked, n), truth), strict=True))
    candidates = []
    for name, K in gains.items():
        if K is None:
            why = notes.get(name)
            candidates.append(Candidate(name, None, None, None, why, None, None, note=why))
            continue
        certified, certificate_error = certificates[name]
        true_cost, true_stable = on_truth[name]
        candidates.append(
            Candidate(
                name=name,
                K=users[name],
                action_error=action_error(K, held_out),
                certified_worst_case_cost=certified,
                certificate_error=certificate_error,
                stable_fraction=float(torch.isfinite(sampled[name]).double().mean()),
                cost_quantiles=_quantiles(sampled[name], scaling),
                true_cost=true_cost,
                true_stable=true_stable,
                note=notes.get(name),
            )
        )
    return candidates


def _certificates(
    evaluation: EvaluationSet,
    gains: torch.Tensor,
    Q: torch.Tensor,
    R: torch.Tensor,
    sigma: torch.Tensor,
    scaling: Scaling,
) -> list[tuple[float | None, str | None]]:
    """Each gain's certified worst-case cost over the set (user units), or why there is none: in
    one call, or, where a gain's certificate cannot be computed, each alone (so that only its
    own says so)."""
    try:
        bounds = worst_case_bound(evaluation.A_bar, evaluation.B_bar, gains, Q, R, evaluation.D, sigma)
    except SolverError as error:
        if len(gains) == 1:
            return [(None, f"the certificate could not be computed: {error}")]
        alone = []
        for i, K in enumerate(gains):
            phase("judging candidates: certificates one gain at a time", i + 1, len(gains))
            alone.append(_certificates(evaluation, K[None], Q, R, sigma, scaling)[0])
        return alone
    return [
        (scaling.cost_to_user(float(bound)), None) if math.isfinite(bound) else (None, _NO_CERTIFICATE)
        for bound in bounds.tolist()
    ]


_NO_CERTIFICATE = (
    "no quadratic certificate exists for this gain on the set: some model in it may not be stabilised"
)


def _quantiles(costs: torch.Tensor, scaling: Scaling) -> dict[str, float | None]:
    """Nearest-rank quantiles (an interpolation between +inf values would be NaN)."""
    ordered = costs.sort().values
    out: dict[str, float | None] = {}
    for name, q in QUANTILES.items():
        value = float(ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))])
        out[name] = scaling.cost_to_user(value) if math.isfinite(value) else None
    return out


def _on_truth(gains: torch.Tensor, truth: UncertainSystem | None) -> list[tuple[float | None, bool | None]]:
    """The stationary cost of each gain (G, m, n) on the true nominal model, with the truth's Q, R
    and sigma, and whether it stabilises it."""
    if truth is None:
        return [(None, None)] * len(gains)
    costs = stationary_cost(truth.A_bar, truth.B_bar, gains, truth.Q, truth.R, truth.sigma).tolist()
    return [(cost, True) if math.isfinite(cost) else (None, False) for cost in costs]


def recommend(
    candidates: list[Candidate],
    objective: Objective,
    samples: int,
    distrusted: set[str] | None = None,
    in_sample: bool = False,
) -> tuple[str, str]:
    """The candidate to deploy and why (docs/fitting.md, "Which gain to deploy"). The expert's
    gain, known only with ground truth, is a reference and never recommended; the `distrusted`
    ones (made from a model the data checks found biased) are left out. `in_sample`: the action
    errors are on the training demonstrations (none held out), where behaviour cloning is the
    minimiser by construction; they are weighed all the same (without them, on 2 demonstrations
    of a batch reactor, the certificate chose a gain costing 1.2-1.5 times the expert's where
    the learned one cost 1.02), and the reason says so."""
    distrusted = distrusted or set()
    deployable = [c for c in candidates if c.K is not None and c.name not in distrusted | {"expert"}]
    if not deployable:
        raise ValueError("no candidate has a gain")  # learned always has one
    name, reason = _by_objective(deployable, objective, samples)
    if in_sample:
        reason += " (action errors on the training steps: nothing was held out)"
    if distrusted:
        reason += f" ({', '.join(sorted(distrusted))} left out: the identified model is biased)"
    return name, reason


def _by_objective(deployable: list[Candidate], objective: Objective, samples: int) -> tuple[str, str]:
    if objective == "imitate":
        return _imitate(deployable)
    if objective == "guarantee":
        certified = [c for c in deployable if c.certified]
        if certified:
            best = min(certified, key=lambda c: (c.certified_worst_case_cost, _order(c)))
            return best.name, f"the lowest certified cost on the set ({best.certified_worst_case_cost:.4g})"
        name, reason = _balanced(deployable, samples)
        return name, f"no candidate is certified on the set; {reason}"
    return _balanced(deployable, samples)


def _balanced(deployable: list[Candidate], samples: int) -> tuple[str, str]:
    """docs/fitting.md, "The rule". Where some candidate is stable on every draw, stability leads:
    those stable on every draw, then the lowest action error within ACTION_ERROR_MARGIN. Where
    none is, the set holds models that no candidate handles, and the demonstrations lead: the
    lowest action error within the margin, then the most stable of those (fractions within two
    standard errors are equal: they differ by the draws, not the gains). In the low-data trial
    (250 fits) stability leading there chose a gain costing more than 1.1 times the best in 8 of
    the 73 fits with no candidate stable on every draw, 3 of them unstable on the true system;
    the demonstrations leading, none. Then the certificate, the sampled p90 cost, the order."""
    most = max(_stable(c) for c in deployable)
    if most == 1:
        stable = [c for c in deployable if _stable(c) == 1]
        shortlist = _within_action_error_margin(stable)
        lead = "stable on every model drawn from the set" + (
            ": the only one" if len(stable) == 1 else f", of those {_action_error_words(stable, shortlist)}"
        )
        closer = min(deployable, key=lambda c: (_error(c), _order(c)))
        if _error(closer) < min(_error(c) for c in stable):
            lead += (
                f" ({closer.name} imitates better, {_error(closer):.4g}, but is not stable on"
                f" {1 - _stable(closer):.0%} of the draws)"
            )
    else:
        imitating = _within_action_error_margin(deployable)
        shortlist = _most_stable(imitating, samples)
        lead = (
            "no candidate is stable on every model drawn from the set"
            f" (the most stable on {most:.0%} of them), so the demonstrations lead:"
            f" {_action_error_words(deployable, imitating)}"
        )
        if len(imitating) > 1:
            top = max(_stable(c) for c in imitating)
            lead += f", of those the most stable ({top:.0%} of draws; {len(shortlist)} within two"
            lead += " standard errors of it)"
    best_certified = _lowest(shortlist, _certified_cost)
    best_sampled = _lowest(best_certified, _p90)
    chosen = min(best_sampled, key=_order)
    if len(shortlist) == 1:
        return chosen.name, lead
    if len(best_certified) < len(shortlist):
        why = f"the lowest certified cost ({_certified_cost(chosen):.4g})"
    elif len(best_sampled) < len(best_certified):
        why = f"the lowest 90 % sampled cost ({_p90(chosen):.4g})"
    else:
        why = f"equal on every figure, by the order {', '.join(PREFERENCE)}"
    return chosen.name, f"{lead}; of those {why}"


def _within_action_error_margin(candidates: list[Candidate]) -> list[Candidate]:
    best = min(_error(c) for c in candidates)
    return [c for c in candidates if _error(c) <= (1 + ACTION_ERROR_MARGIN) * best]


def _action_error_words(candidates: list[Candidate], kept: list[Candidate]) -> str:
    best = min(_error(c) for c in candidates)
    if len(kept) == 1:
        return f"the lowest held-out action error ({best:.4g})"
    margin = f"{ACTION_ERROR_MARGIN:.0%}"
    return f"a held-out action error within {margin} of the lowest ({best:.4g}, {len(kept)} such)"


def _most_stable(candidates: list[Candidate], samples: int) -> list[Candidate]:
    """Those within two standard errors, 2 sqrt(p (1 - p) / N), of the highest stable fraction p."""
    most = max(_stable(c) for c in candidates)
    margin = 2 * math.sqrt(most * (1 - most) / samples)
    return [c for c in candidates if _stable(c) >= most - margin]


def _lowest(candidates: list[Candidate], figure: Callable[[Candidate], float]) -> list[Candidate]:
    """Those within TIE_TOLERANCE (relative) of the lowest value of `figure`: costs closer than
    that are a tie, not a difference."""
    best = min(figure(c) for c in candidates)
    return [c for c in candidates if figure(c) <= best * (1 + TIE_TOLERANCE) or figure(c) == best]


def _imitate(deployable: list[Candidate]) -> tuple[str, str]:
    chosen = min(deployable, key=lambda c: (_error(c), _order(c)))
    return chosen.name, f"the lowest held-out action error ({_error(chosen):.4g}); stability not weighed"


def _stable(c: Candidate) -> float:
    return c.stable_fraction or 0.0


def _error(c: Candidate) -> float:
    return c.action_error if c.action_error is not None else math.inf


def _certified_cost(c: Candidate) -> float:
    return c.certified_worst_case_cost if c.certified_worst_case_cost is not None else math.inf


def _p90(c: Candidate) -> float:
    value = (c.cost_quantiles or {}).get("p90")
    return value if value is not None else math.inf


def _order(c: Candidate) -> int:
    return PREFERENCE.index(c.name) if c.name in PREFERENCE else len(PREFERENCE)
