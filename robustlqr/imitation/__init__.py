"""Imitation learning through the LQR layers: the engine the worker runs, and the paper's
synthetic expert."""

from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.engine import fit, fit_group, warm_up
from robustlqr.imitation.expert import UncertainSystem, demonstrations, synthetic_expert, validation_cost
from robustlqr.imitation.outcome import FitOutcome, IterationReport
from robustlqr.imitation.phases import FitInterruptedError, listening
from robustlqr.imitation.run import FitError, group_key
from robustlqr.imitation.spec import FitSpec, SpecError

__all__ = [
    "FitError",
    "FitOutcome",
    "FitSpec",
    "FitInterruptedError",
    "IterationReport",
    "SpecError",
    "Trajectory",
    "UncertainSystem",
    "demonstrations",
    "fit",
    "fit_group",
    "group_key",
    "listening",
    "synthetic_expert",
    "validation_cost",
    "warm_up",
]
