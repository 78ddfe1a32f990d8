"""How the services draw their plots: one at a time, every label as plain text, every figure
closed whatever happens; log scales labelled in plain text too (`log_scale`).

- One at a time: matplotlib's pyplot and its text layout are not thread-safe, and requests run
  in a thread pool (a fit's dashboard page asks for four plots at once; drawn together, they
  failed in matplotlib's mathtext parser).
- Plain text: labels carry what users typed (fit and batch names). Parsed as mathtext, a name
  such as `$x^$`, `$\\foo$` or 25 nested `\\sqrt{` made the plot a 500 every time.
- Closed: a figure left open by a drawing that raised stays in pyplot's registry for the life of
  the process (a hostile round measured the API growing by about 600 MB over 300 such requests).
"""

import functools
import math
import threading
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar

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


_SUPERSCRIPTS = str.maketrans(
    "-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079"
)


def power_of_ten(value: float) -> str:
    """A decade's tick label in plain text: 10\u207b\u00b3, 10\u2070, -10\u00b2 (matplotlib's
    own are mathtext, shown raw with mathtext off); "0" at 0, "" between decades."""
    if value == 0:
        return "0"
    exponent = math.log10(abs(value))
    if abs(exponent - round(exponent)) > 1e-9:
        return ""
    return ("-" if value < 0 else "") + "10" + str(round(exponent)).translate(_SUPERSCRIPTS)


def log_scale(axis: Any, scale: str = "log", **options: Any) -> None:
    """The axis's y scale set to `scale` (log or symlog, with matplotlib's `options`), its
    decades labelled in plain text."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    axis.set_yscale(scale, **options)
    axis.yaxis.set_major_formatter(FuncFormatter(lambda value, _: power_of_ten(value)))
    axis.yaxis.set_minor_formatter(NullFormatter())
