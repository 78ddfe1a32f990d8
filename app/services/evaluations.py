"""Evaluations: how a given gain behaves on a given system, answered at once."""

import math

from app.core.config import Settings
from app.schemas import EvaluationCreate, EvaluationOut
from app.services.errors import InvalidError
from robustlqr import evaluate
from robustlqr.errors import RobustLQRError


def evaluation(body: EvaluationCreate, settings: Settings) -> EvaluationOut:
    """The gain's spectral radius, stationary cost and (given D) worst-case bound on the model,
    whose sizes are held to the same limits as a dataset's (n, m)."""
    single = body.A is not None or body.B is not None
    if single == (body.A_bar is not None or body.B_bar is not None) or (
        single and (body.A is None or body.B is None)
    ):
        raise InvalidError("give either A and B, or A_bar, B_bar and D", "A")
    if not single and (body.A_bar is None or body.B_bar is None):
        raise InvalidError("a nominal model needs A_bar and B_bar", "A_bar")
    A, B = (body.A, body.B) if single else (body.A_bar, body.B_bar)
    assert A is not None and B is not None  # the checks above: the model given has both
    n, m = len(A), len(body.K)
    if n > settings.max_state_dim:
        raise InvalidError(f"at most {settings.max_state_dim} states, got {n}", "A" if single else "A_bar")
    if m > settings.max_action_dim:
        raise InvalidError(f"at most {settings.max_action_dim} inputs (rows of K), got {m}", "K")
    Q = body.Q if body.Q is not None else [[float(i == j) for j in range(n)] for i in range(n)]
    R = body.R if body.R is not None else [[float(i == j) for j in range(m)] for i in range(m)]
    try:
        radius = float(evaluate.spectral_radius(A, B, body.K))
        cost = float(evaluate.stationary_cost(A, B, body.K, Q, R, body.sigma))
        bound = None
        if body.D is not None:
            bound = float(evaluate.worst_case_bound(A, B, body.K, Q, R, body.D, body.sigma))
    except RobustLQRError as error:
        field = error.field
        if not single and field is not None:
            field = {"A": "A_bar", "B": "B_bar"}.get(field, field)
        raise InvalidError(str(error), field) from None
    return EvaluationOut(
        spectral_radius=radius,
        stable=radius < 1,
        stationary_cost=_finite(cost),
        worst_case_bound=_finite(bound),
    )


def _finite(value: float | None) -> float | None:
    return value if value is not None and not math.isinf(value) else None
