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


CONSTANTS = "LIMIT = {value}\n"

KERNEL = """
import numba

from kernels.constants import LIMIT

@numba.njit(cache=True)
def clipped(x):
    return min(x, LIMIT)
"""

RUN_KERNEL = """
import sys
sys.path.insert(0, {folder!r})
from kernels import kernel
from robustlqr.layers import _kernel_cache
if {guarded}:
    _kernel_cache.keep_consistent([kernel])
print(kernel.clipped(100.0))
"""


def test_a_kernels_cache_is_dropped_when_a_constant_it_imports_changes(tmp_path):
    """numba freezes a module-level constant into the machine code it caches; the constant's
    module is among the sources the stamp hashes."""
    importlib.invalidate_caches()
    package = tmp_path / "kernels"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "kernel.py").write_text(KERNEL)
    (package / "constants.py").write_text(CONSTANTS.format(value="3.0"))

    def run(guarded):
        script = textwrap.dedent(RUN_KERNEL.format(folder=str(tmp_path), guarded=guarded))
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
        return float(done.stdout)

    assert run(guarded=True) == 3.0
    (package / "constants.py").write_text(CONSTANTS.format(value="5.0"))
    assert run(guarded=False) == 3.0  # numba alone: the constant frozen in the cache
    assert run(guarded=True) == 5.0
    assert run(guarded=True) == 5.0


def test_the_stamp_covers_the_modules_whose_constants_the_robust_layers_kernels_read():
    from robustlqr.layers import _kernel_cache

    names = {path.name for path in _kernel_cache.sources(_kernel_cache._kernel_files(), "robustlqr")}
    kernels = {f"{name}.py" for name in _kernel_cache.KERNELS}
    assert names == kernels | {"_newton.py", "robust_kkt.py", "_kernel_cache.py"}
