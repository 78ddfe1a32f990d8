"""Typed errors raised by the library.

Every failure a caller can act on has its own class, so that the imitation engine and the
service can tell bad input (a 4xx for a user) from a numerical failure (a fit that fails
with a message) without parsing strings. All derive from `RobustLQRError`, except torch's own
`LinAlgError`, named here for the callers that catch it.
"""

import contextlib
from collections.abc import Iterator

import torch


class RobustLQRError(Exception):
    """Base class of every error this library raises on purpose; `field` names the argument at
    fault where one is (None where the failure is not one argument's)."""

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


class ShapeError(RobustLQRError, ValueError):
    """An input has the wrong number of dimensions or sizes that do not fit together."""


class NonFiniteError(RobustLQRError, ValueError):
    """An input holds NaN or infinity."""


class NotPositiveDefiniteError(RobustLQRError, ValueError):
    """A matrix that must be symmetric positive definite (Q, R, D) is not."""


class NotPositiveError(RobustLQRError, ValueError):
    """A scalar that must be positive (sigma; non-negative where zero is allowed) is not."""


class ArgumentError(RobustLQRError, ValueError):
    """An argument's value is not one the function accepts (an unknown name, a missing piece)."""


class NotStabilizableError(RobustLQRError):
    """No linear state feedback makes the closed loop stable, so no LQR gain exists."""


class UnstableClosedLoopError(RobustLQRError):
    """A computation needs a stable closed loop A + B K and the given one is not."""


class SolverError(RobustLQRError):
    """A numerical solver did not return a solution that passes its checks."""


class SolverCrashedError(SolverError):
    """A native solver crashed inside a call (Clarabel's Rust panics reach Python as pyo3's
    PanicException): that solve failed; the process goes on."""


PROCESS_EXITS = (SystemExit, KeyboardInterrupt, GeneratorExit)
"""The BaseExceptions that end the process or a generator: never turned into a solver's failure."""


@contextlib.contextmanager
def solver_crashes_as_errors(what: str) -> Iterator[None]:
    """Around a call into a native solver: a crash of it (a BaseException that is not one of
    PROCESS_EXITS, so it would pass every `except Exception` and end the process) raised as a
    `SolverCrashedError`, the failure of this solve alone."""
    try:
        yield
    except PROCESS_EXITS:
        raise
    except Exception:
        raise
    except BaseException as crash:
        raise SolverCrashedError(f"{what}: the solver crashed ({type(crash).__name__}: {crash})") from crash


class InfeasibleError(SolverError):
    """The optimisation problem has no feasible point; for the robust layer: no gain
    guarantees a finite cost for every model in the uncertainty set."""


class InaccurateSolutionError(SolverError):
    """The solver stopped without reaching the required tolerance (its residuals are
    reported in the message)."""


# torch.linalg takes LinAlgError from torch._C without re-exporting it, and torch._C's stubs omit it.
LinAlgError: type[RuntimeError] = torch.linalg.LinAlgError  # type: ignore[attr-defined]
"""torch.linalg's error for a singular input (not one of ours: torch raises it inside a layer or a loss)."""
