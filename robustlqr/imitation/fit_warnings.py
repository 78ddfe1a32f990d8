"""What the user must know about a fit's gain (`FitOutcome.warnings`): data that do not identify
the model, a confidence set shrunk before the fit, a gain worse than both baselines, a gain that
destabilises the identified model or the fit's own, no certificate over D, a gain that never
moved."""

import dataclasses

import torch

from robustlqr.assessment import spectral_radius
from robustlqr.imitation.identify import Identification
from robustlqr.imitation.outcome import FitOutcome

UNMOVED_TOLERANCE = 1e-9
# A learned gain is "worse than every baseline" past this relative margin: action errors that
# close differ by the demonstrations' noise, not by the method.
BASELINE_MARGIN = 0.05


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
        warnings.append(
            f"the demonstrations do not identify [A, B]: the regressor [x; u] has rank {i.rank} of"
            f" {k}: some direction of [x; u] is never excited (actions that are an exact linear"
            " function of the states, a state that never varies, or fewer steps than n + m);"
            f"{start} D_hat is regularised along the directions the data do not excite"
        )
    if outcome.D_shrink_factor > 1:
        warnings.append(
            f"no gain is robustly stabilising over the data's {i.confidence:.0%} confidence set:"
            f" D was multiplied by {outcome.D_shrink_factor:g} before the fit, so the set is smaller"
            " than the data support"
        )
    baselines = [b.action_error for b in outcome.baselines.values() if b.action_error is not None]
    if baselines and outcome.action_error > (1 + BASELINE_MARGIN) * max(baselines):
        named = ", ".join(
            f"{name.replace('_', ' ')} {b.action_error:.4g}"
            for name, b in outcome.baselines.items()
            if b.action_error is not None
        )
        warnings.append(
            f"the learned gain's {outcome.action_error_on} action error ({outcome.action_error:.4g})"
            f" is worse than every baseline's ({named})"
        )
    identified_radius = float(spectral_radius(i.A_hat, i.B_hat, K))
    if not identified_radius < 1:
        warnings.append(
            "the learned gain destabilises the model identified from the demonstrations"
            f" (closed-loop spectral radius {identified_radius:.4g})"
        )
    if not outcome.spectral_radius < 1:
        warnings.append(
            "the learned gain destabilises the fit's own model [A_bar, B_bar]"
            f" (closed-loop spectral radius {outcome.spectral_radius:.4g})"
        )
    if outcome.worst_case_cost == float("inf"):
        warnings.append(
            "the gain has no certificate over the set D (the identified confidence set unless D"
            " was given or learned): some model in it may not be stabilised by the gain"
        )
    moved = float((K - K_start).norm())
    if outcome.iterations > 0 and moved <= UNMOVED_TOLERANCE * max(float(K_start.norm()), 1e-300):
        warnings.append(
            f"the gain is the initial one (from {outcome.started_from}): none of the"
            f" {outcome.iterations} iterations lowered the {outcome.action_error_on} loss"
            f" ({outcome.steps_rejected} steps rejected)"
        )
    return dataclasses.replace(outcome, warnings=warnings)
