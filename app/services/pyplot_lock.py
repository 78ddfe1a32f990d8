"""The services' plots are drawn one at a time: matplotlib's pyplot and its text layout are
not thread-safe, and requests run in a thread pool (a fit's dashboard page asks for four plots
at once; drawn together, they failed in matplotlib's mathtext parser)."""

import functools
import threading
from collections.abc import Callable
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")
_DRAWING = threading.RLock()


def one_at_a_time(draw: Callable[P, R]) -> Callable[P, R]:
    """`draw`, holding the one lock every plot is drawn under."""

    @functools.wraps(draw)
    def drawn(*args: P.args, **kwargs: P.kwargs) -> R:
        with _DRAWING:
            return draw(*args, **kwargs)

    return drawn
