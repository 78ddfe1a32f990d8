"""What a fit is doing outside its iterations, told as it goes, and a way to stop it there.

The work before a fit's first iteration (the data's preparation, the robust layer's set shrunk
until the program solves) and after its last (the candidates judged: certificates, sampled
models) can take minutes on a large system, with no iteration to report. The code doing it
calls `phase("judging candidates", done, total)` at each of its steps; whoever runs the fit
listens (`listening(listener)`): the listener is given the words ("judging candidates: 2 of
5") and returns True to stop the fit, which `phase` then does by raising
`FitInterruptedError`.
Without a listener, `phase` does nothing.
"""

import contextlib
from collections.abc import Callable, Iterator
from contextvars import ContextVar

Listener = Callable[[str], bool]
"""Given what the fit is doing now, in words; True: stop it."""

_listener: ContextVar[Listener | None] = ContextVar("rlqr_phase_listener", default=None)


class FitInterruptedError(Exception):
    """The listener asked the fit to stop (between iterations, the callbacks do that). Not a
    fit's failure: the fit was stopped, at the phase named in the message."""


def phase(what: str, done: int | None = None, total: int | None = None) -> None:
    """Tell the listener what the fit is doing (`done` of `total` steps, where counted); raise
    `FitInterruptedError` if it says stop."""
    listener = _listener.get()
    if listener is None:
        return
    words = what if done is None else f"{what}: {done} of {total}"
    if listener(words):
        raise FitInterruptedError(words)


@contextlib.contextmanager
def listening(listener: Listener | None) -> Iterator[None]:
    """`listener` hears the phases of the fits run inside."""
    token = _listener.set(listener)
    try:
        yield
    finally:
        _listener.reset(token)
