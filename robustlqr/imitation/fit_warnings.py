"""What the user must know about a fit's gain (`FitOutcome.warnings`, each with a stable code):
data that do not identify the model, a confidence set shrunk before the fit, a gain worse than
another candidate on the evaluation set, a gain that destabilises the identified model or the
fit's own, no certificate over the fit's D, a gain that never moved."""

import dataclasses

import torch
from scipy.stats import chi2

from robustlqr.assessment import spectral_radius
from robustlqr.imitation.candidates import ACTION_ERROR_MARGIN, Candidate, Robustness
from robustlqr.imitation.identify import Identification
from robustlqr.imitation.outcome import FitOutcome, FitWarning, WarningCode

UNMOVED_TOLERANCE = 1e-9
# A candidate stabilising this larger a share of the sampled models is clearly more robust.
STABILITY_MARGIN = 0.05
# A fit whose best loss in its last tenth is this much (relative) below the best before it was
# still improving.
CONVERGED_TOLERANCE = 1e-3


def with_warnings(
    outcome: FitOutcome, identification: Identification, K: torch.Tensor, K_start: torch.Tensor
) -> FitOutcome:
    """`outcome` with these warnings after those it has; `identification`, the outcome's gain K
    and the fit's first gain K_start in the fit's internal units (the outcome is in the user's)."""
    i = identification
    k = i.D_hat.shape[0]
    warnings = list(outcome.warnings)
    if not i.identifiable:
        start = (
            ""
            if outcome.started_from == "the given values"
            else f" the fit started from {outcome.started_from} (among the models the data allow), and"
        )
        message = (
            f"the demonstrations do not identify [A, B]: the regressor [x; u] has rank {i.rank} of"
            f" {k}: some direction of [x; u] is never excited (actions that are an exact linear"
            " function of the states, a state that never varies, or fewer steps than n + m);"
            f"{start} D_hat is regularised along the directions the data do not excite"
        )
        warnings.append(FitWarning(WarningCode.NOT_IDENTIFIABLE, message))
    if outcome.D_shrink_factor > 1:
        dof = k * i.A_hat.shape[0]
        confidence = float(chi2.cdf(chi2.ppf(i.confidence, dof) / outcome.D_shrink_factor, dof))
        message = (
            f"no gain is robustly stabilising over the data's {i.confidence:.0%} confidence set:"
            f" D was multiplied by {outcome.D_shrink_factor:g} before the fit, so the fit's set is the"
            f" data's {confidence:.3g} confidence set, much smaller than the data support (too few or"
            " too little exciting demonstrations for a certificate)"
        )
        warnings.append(FitWarning(WarningCode.CONFIDENCE_SET_SHRUNK, message))
    warnings += _worse_than_candidates(outcome.robustness, in_sample=outcome.action_error_on == "training")
    identified_radius = float(spectral_radius(i.A_hat, i.B_hat, K))
    if not identified_radius < 1:
        message = (
            "the learned gain destabilises the model identified from the demonstrations"
            f" (closed-loop spectral radius {identified_radius:.4g})"
        )
        warnings.append(FitWarning(WarningCode.DESTABILISES_IDENTIFIED_MODEL, message))
    if not outcome.spectral_radius < 1:
        message = (
            "the learned gain destabilises the fit's own model [A_bar, B_bar]"
            f" (closed-loop spectral radius {outcome.spectral_radius:.4g})"
        )
        warnings.append(FitWarning(WarningCode.DESTABILISES_OWN_MODEL, message))
    if outcome.worst_case_cost == float("inf"):
        message = (
            "the gain has no certificate over the fit's own set D (the identified confidence set"
            " unless D was given or learned): some model in it may not be stabilised by the gain"
        )
        warnings.append(FitWarning(WarningCode.NO_CERTIFICATE_OVER_FIT_SET, message))
    moved = float((K - K_start).norm())
    if outcome.iterations > 0 and moved <= UNMOVED_TOLERANCE * max(float(K_start.norm()), 1e-300):
        message = (
            f"the gain is the initial one (from {outcome.started_from}): none of the"
            f" {outcome.iterations} iterations lowered the {outcome.action_error_on} loss"
            f" ({outcome.steps_rejected} steps rejected)"
        )
        warnings.append(FitWarning(WarningCode.GAIN_UNMOVED, message))
    warnings += _training(outcome)
    warnings += [FitWarning(WarningCode(code), message) for code, message in outcome.data_checks.findings()]
    return dataclasses.replace(outcome, warnings=warnings)


def _training(outcome: FitOutcome) -> list[FitWarning]:
    """Divergences the fit backed off from, and a loss still falling at the end."""
    warnings = []
    if outcome.backoffs:
        where = "; ".join(
            f"iteration {b.iteration} ({b.loss:.4g} against {b.best_loss:.4g} at {b.best_iteration})"
            for b in outcome.backoffs
        )
        message = (
            f"the {outcome.action_error_on} loss diverged {len(outcome.backoffs)} time(s): {where}; each"
            " time the fit went back to its best iterate and halved the learning rate, to"
            f" {outcome.backoffs[-1].lr:.4g} at the end"
        )
        warnings.append(FitWarning(WarningCode.DIVERGED, message))
    losses = [h.validation_loss if h.validation_loss is not None else h.train_loss for h in outcome.history]
    tail = max(len(losses) // 10, 1)
    # Only on the held-out loss: without validation data the history has minibatch losses alone.
    held_out = outcome.action_error_on == "validation"
    if held_out and outcome.best_iteration is not None and len(losses) >= 10 and not outcome.stopped:
        before_tail = min(losses[:-tail])
        best = losses[outcome.best_iteration - 1]
        if outcome.best_iteration > len(losses) - tail and best < (1 - CONVERGED_TOLERANCE) * before_tail:
            message = (
                f"not converged: the {outcome.action_error_on} loss fell by"
                f" {1 - best / before_tail:.2%} in the last {tail} of {len(losses)} iterations (best"
                f" at iteration {outcome.best_iteration}); more iterations may give a better gain"
            )
            warnings.append(FitWarning(WarningCode.NOT_CONVERGED, message))
    return warnings


def _worse_than_candidates(robustness: Robustness, in_sample: bool) -> list[FitWarning]:
    """One warning for each way another candidate is clearly better than the learned gain on the
    evaluation set: a lower held-out action error (past ACTION_ERROR_MARGIN), a certificate the
    learned gain lacks or a lower certified cost (past the same margin), a larger share of the
    sampled models stabilised (past STABILITY_MARGIN). The expert, a reference, is left out, and
    so are the candidates the recommendation left out; action errors on the training steps
    (`in_sample`: none held out) are not compared, since cloning minimises them by construction."""
    learned = robustness.candidate("learned")
    skipped = {"learned", "expert", *robustness.left_out}
    others = [c for c in robustness.candidates if c.K is not None and c.name not in skipped]
    margin = 1 + ACTION_ERROR_MARGIN
    better = {
        "held-out action error": [
            (c, c.action_error)
            for c in others
            if not in_sample
            and c.action_error is not None
            and learned.action_error is not None
            and learned.action_error > margin * c.action_error
        ],
        "certified worst-case cost on the set": [
            (c, c.certified_worst_case_cost)
            for c in others
            if c.certified_worst_case_cost is not None
            and (
                learned.certified_worst_case_cost is None
                or learned.certified_worst_case_cost > margin * c.certified_worst_case_cost
            )
        ],
        "share of sampled models stabilised": [
            (c, c.stable_fraction)
            for c in others
            if c.stable_fraction is not None
            and (learned.stable_fraction or 0.0) + STABILITY_MARGIN < c.stable_fraction
        ],
    }
    warnings = []
    for figure, wins in better.items():
        if not wins:
            continue
        own = _figure(learned, figure)
        named = ", ".join(f"{c.name} {value:.4g}" for c, value in wins if value is not None)
        message = (
            f"on the {figure}, the learned gain ({own}) is worse than {named}; recommended:"
            f" {robustness.recommended} ({robustness.recommendation_reason})"
        )
        warnings.append(FitWarning(WarningCode.WORSE_THAN_CANDIDATE, message))
    return warnings


def _figure(candidate: Candidate, figure: str) -> str:
    value = {
        "held-out action error": candidate.action_error,
        "certified worst-case cost on the set": candidate.certified_worst_case_cost,
        "share of sampled models stabilised": candidate.stable_fraction,
    }[figure]
    return "none" if value is None else f"{value:.4g}"
