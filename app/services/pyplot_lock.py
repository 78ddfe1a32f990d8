"""How the services draw their plots: one at a time, every label as plain text, every figure
closed whatever happens.

- One at a time: matplotlib's pyplot and its text layout are not thread-safe, and requests run
  in a thread pool (a fit's dashboard page asks for four plots at once; drawn together, they
  failed in matplotlib's mathtext parser).
- Plain text: labels carry what users typed (fit and batch names). Parsed as mathtext, a name
  such as `$x^$`, `$\\foo$` or 25 nested `\\sqrt{` made the plot a 500 every time.
- Closed: a figure left open by a drawing that raised stays in pyplot's registry for the life of
  the process (a hostile round measured the API growing by about 600 MB over 300 such requests).
"""

import functools
import threading
from collections.abc import Callable
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")
_DRAWING = threading.RLock()


def one_at_a_time(draw: Callable[P, R]) -> Callable[P, R]:
    """`draw`, holding the one lock every plot is drawn under, with mathtext off, and every
    figure closed after it, whether it returned or raised."""

    @functools.wraps(draw)
    def drawn(*args: P.args, **kwargs: P.kwargs) -> R:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        with _DRAWING, matplotlib.rc_context({"text.parse_math": False}):
            try:
                return draw(*args, **kwargs)
            finally:
                plt.close("all")

    return drawn
