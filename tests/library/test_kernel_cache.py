"""numba's cache of functions that call functions of another file: stale after the callee's file
changes, until `_kernel_cache.keep_consistent` drops it."""

import importlib
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.processes  # each run is a fresh process, reading numba's cache from disk

CALLEE = """
import numba

@numba.njit(cache=True)
def offset():
    return {value}
"""

CALLER = """
import numba
import callee

@numba.njit(cache=True)
def shifted(x):
    return x + callee.offset()
"""

RUN = """
import sys
sys.path.insert(0, {folder!r})
import callee, caller
from robustlqr.layers import _kernel_cache
if {guarded}:
    _kernel_cache.keep_consistent([callee, caller])
print(caller.shifted(1.0))
"""


def _run(folder, guarded):
    """caller.shifted(1.0) in a fresh process (numba's cache read from disk)."""
    script = textwrap.dedent(RUN.format(folder=str(folder), guarded=guarded))
    return float(
        subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    )


def test_a_callers_cache_is_dropped_when_a_callee_in_another_file_changes(tmp_path):
    importlib.invalidate_caches()
    (tmp_path / "caller.py").write_text(CALLER)
    (tmp_path / "callee.py").write_text(CALLEE.format(value="1.0"))
    assert _run(tmp_path, guarded=True) == 2.0
    (tmp_path / "callee.py").write_text(CALLEE.format(value="10.0"))
    assert _run(tmp_path, guarded=False) == 2.0  # numba alone: the caller's stale code
    assert _run(tmp_path, guarded=True) == 11.0
    assert _run(tmp_path, guarded=True) == 11.0  # and recorded: consistent from then on
