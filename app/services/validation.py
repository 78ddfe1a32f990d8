"""Checks of request bodies against each other and the limits, as errors naming the field."""

from app.core.config import Settings
from app.schemas import GroundTruth, TrajectoryIn
from app.services.errors import InvalidError
from robustlqr import _checks
from robustlqr.errors import RobustLQRError


def invalid(field: str, message: str) -> InvalidError:
    return InvalidError(f"{field}: {message}", field)


def trajectories(
    items: list[TrajectoryIn], settings: Settings, field: str = "trajectories"
) -> tuple[int, int, list[int]]:
    """n, m and the lengths of consistent trajectories within the limits."""
    if not 1 <= len(items) <= settings.max_trajectories:
        raise invalid(field, f"1 to {settings.max_trajectories} trajectories, got {len(items)}")
    n: int | None = None
    m: int | None = None
    lengths = []
    for i, t in enumerate(items):
        here = f"{field}[{i}]"
        if not t.actions:
            raise invalid(f"{here}.actions", "a trajectory needs at least one action")
        if len(t.states) != len(t.actions) + 1:
            raise invalid(
                f"{here}.states",
                f"needs one row more than actions: {len(t.states)} states, {len(t.actions)} actions",
            )
        if len(t.actions) > settings.max_trajectory_length:
            raise invalid(
                f"{here}.actions", f"at most {settings.max_trajectory_length} steps, got {len(t.actions)}"
            )
        for name, rows, expected, limit in (
            ("states", t.states, n, settings.max_state_dim),
            ("actions", t.actions, m, settings.max_action_dim),
        ):
            widths = {len(row) for row in rows}
            if len(widths) != 1:
                raise invalid(f"{here}.{name}", "rows of different lengths (ragged array)")
            (width,) = widths
            if not 1 <= width <= limit:
                raise invalid(f"{here}.{name}", f"rows must have 1 to {limit} entries, got {width}")
            if expected is not None and width != expected:
                raise invalid(f"{here}.{name}", f"rows of {width} entries, but trajectory 0 has {expected}")
        n, m = len(t.states[0]), len(t.actions[0])
        lengths.append(len(t.actions))
    assert n is not None and m is not None  # set by the first of at least one trajectory
    values = sum((length + 1) * n + length * m for length in lengths)
    if values > settings.max_dataset_values:
        raise invalid(field, f"{values} numbers; a dataset holds at most {settings.max_dataset_values}")
    return n, m, lengths


def ground_truth(truth: GroundTruth, n: int, m: int) -> None:
    checks = {
        "A_bar": lambda v: _checks.matrix("A_bar", v, n, n),
        "B_bar": lambda v: _checks.matrix("B_bar", v, n, m),
        "D": lambda v: _checks.positive_definite("D", v, n + m),
        "Q": lambda v: _checks.positive_definite("Q", v, n),
        "R": lambda v: _checks.positive_definite("R", v, m),
        "K": lambda v: _checks.matrix("K", v, m, n),
    }
    for name, check in checks.items():
        value = getattr(truth, name)
        if value is None:
            continue
        try:
            if not value or len({len(row) for row in value}) != 1:
                raise RobustLQRError("must be a non-empty matrix with rows of equal length")
            check(value)
        except RobustLQRError as error:
            raise invalid(f"ground_truth.{name}", str(error)) from None
