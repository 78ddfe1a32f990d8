"""How the dashboard writes values: numbers to four significant digits, times in UTC, durations
in words, a spec as rows of dotted paths. Registered as Jinja filters and tests."""

import math
from collections.abc import Iterator
from datetime import datetime
from typing import Any

from jinja2 import Environment

DASH = "–"


def number(value: Any, digits: int = 4) -> str:
    """A number as people read it: 0.1235, 1.235e-5, 1.235e4; integers as they are."""
    if value is None:
        return DASH
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if not isinstance(value, float):
        return str(value)
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "∞" if value > 0 else "-∞"
    if value == 0:
        return "0"
    text = f"{value:.{digits}g}"
    if "e" in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}e{int(exponent)}"
    return text


def percent(value: Any) -> str:
    return DASH if value is None else f"{100 * value:.2f} %"


def timestamp(value: datetime | None) -> str:
    return DASH if value is None else value.strftime("%Y-%m-%d %H:%M:%S")


def duration(seconds: float | None) -> str:
    if seconds is None:
        return DASH
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, rest = divmod(round(seconds), 60)
    if minutes < 60:
        return f"{minutes} min {rest:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


def lengths(values: list[int]) -> str:
    """A dataset's trajectory lengths: "16 × 10 steps", or their range and mean."""
    if not values:
        return DASH
    if len(set(values)) == 1:
        return f"{len(values)} × {values[0]} steps"
    return f"{min(values)}–{max(values)} steps (mean {sum(values) / len(values):.1f})"


def is_matrix(value: Any) -> bool:
    return (
        isinstance(value, list)
        and bool(value)
        and all(isinstance(row, list) and all(isinstance(x, int | float) for x in row) for row in value)
    )


def spec_rows(spec: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """The spec's fields as (dotted path, value) rows, nested maps flattened; a matrix stays
    whole (the template draws it as a table)."""
    for name, value in spec.items():
        path = f"{prefix}{name}"
        if isinstance(value, dict) and value:
            yield from spec_rows(value, f"{path}.")
        else:
            yield path, value


def value(value: Any) -> str:
    """A spec value that is not a matrix: numbers formatted, lists comma-separated."""
    if isinstance(value, list):
        return ", ".join(number(x) for x in value) if value else "none"
    if isinstance(value, dict):
        return "none"
    if value is None:
        return "default"
    return number(value) if isinstance(value, int | float) else str(value)


def install(environment: Environment) -> None:
    environment.filters.update(
        number=number,
        percent=percent,
        timestamp=timestamp,
        duration=duration,
        lengths=lengths,
        spec_rows=spec_rows,
        value=value,
    )
    environment.tests["matrix"] = is_matrix
