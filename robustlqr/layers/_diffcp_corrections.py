"""diffcp's two corrections, in force only around the solves that go through it.

- `_clarabel_fix`: diffcp 1.1.9 inverts Clarabel's PSD row permutation wrongly from size 4 on;
  corrected only where a probe of diffcp's own functions shows the bug.
- `_refinement`: Newton refinement of Clarabel's solutions to near machine precision.

Both replace functions of `diffcp.cone_program`. `corrected()` puts them in place on entry and
diffcp's own back on exit; nested and concurrent uses share one installation (the last to leave
restores), so importing this library changes nothing in diffcp for the rest of the process.
They were written against diffcp 1.1 (its `solve_internal` signature): another release is
refused with a clear error instead of being patched blindly.
"""

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from importlib.metadata import version

from diffcp import cone_program

from robustlqr.layers import _clarabel_fix, _refinement

SUPPORTED_DIFFCP = "1.1."
FIX_PERMUTATION = True
"""Whether `corrected()` fixes the permutation (tests turn it off to show what the bug does)."""

_lock = threading.Lock()
_users = 0
_diffcps_own: dict[str, object] = {}


@contextmanager
def corrected() -> Iterator[None]:
    """diffcp with the corrections in place, for the duration of the block."""
    _enter()
    try:
        yield
    finally:
        _leave()


def _enter() -> None:
    global _users
    with _lock:
        if _users == 0:
            _install()
        _users += 1


def _leave() -> None:
    global _users
    with _lock:
        _users -= 1
        if _users == 0:
            for name, function in _diffcps_own.items():
                setattr(cone_program, name, function)
            _diffcps_own.clear()


def _install() -> None:
    installed = version("diffcp")
    if not installed.startswith(SUPPORTED_DIFFCP):
        raise RuntimeError(
            f"the diffcp corrections were written for diffcp {SUPPORTED_DIFFCP}x, this is {installed}"
        )
    replacements: dict[str, Callable[..., object]] = {"solve_internal": _refinement.refined_solve_internal}
    inverse = _clarabel_fix.replacement_inverse() if FIX_PERMUTATION else None
    if inverse is not None:
        replacements["inverse_permute_psd_solution"] = inverse
    for name, function in replacements.items():
        _diffcps_own[name] = getattr(cone_program, name)
        setattr(cone_program, name, function)
    if FIX_PERMUTATION and not _clarabel_fix.psd_round_trip_is_identity():
        raise RuntimeError("diffcp's PSD permutation could not be corrected")
