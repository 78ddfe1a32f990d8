"""The compiled kernels where they are deployed: an install tree that is read-only (a system
package, a Docker image run as another user) with its cache compiled at install time, one with
no cache and nowhere to write one, and numba's JIT turned off (the reference paths)."""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
import torch

import robustlqr
from robustlqr.assessment import worst_case_bound
from robustlqr.layers import compile_kernels, robust_lqr

pytestmark = pytest.mark.processes  # each case is a fresh process

PROBLEM = """
import torch
A = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=torch.float64)
B = torch.tensor([[0.0], [0.1]], dtype=torch.float64)
Q, R = torch.eye(2, dtype=torch.float64), torch.eye(1, dtype=torch.float64)
D = 400.0 * torch.eye(3, dtype=torch.float64)
"""

REPORT = """
import json, robustlqr
from robustlqr.layers import _kernel_cache, _kernel_newton, _kernel_fixed_gain
from numba.core.registry import CPUDispatcher
modules = (_kernel_newton, _kernel_fixed_gain)
kernels = [f for m in modules for f in vars(m).values() if isinstance(f, CPUDispatcher)]
locators = sorted({type(f._cache._impl.locator).__name__ for f in kernels})
"""


@pytest.fixture
def read_only_copy():
    """The package, its compiled cache included (modification times kept: numba checks them),
    in a folder no one may write (outside pytest's, which only its owner may enter)."""
    compile_kernels()  # the tree's cache is complete
    folder = Path(tempfile.mkdtemp(prefix="rlqr-read-only-"))
    site = folder / "site"
    shutil.copytree(Path(robustlqr.__file__).parent, site / "robustlqr")
    for path, _, files in os.walk(site):
        for name in files:
            os.chmod(Path(path) / name, 0o444)
        os.chmod(path, 0o555)
    os.chmod(folder, 0o755)
    yield site
    for path, _, _ in os.walk(folder):
        os.chmod(path, 0o755)
    shutil.rmtree(folder)


def run_as_another_user(script: str, site: Path, **environment: str) -> dict:
    """`script` in a fresh process on the read-only copy, as a user who owns nothing here (root
    writes anywhere), its home not writable; its last line of output, as JSON."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env |= {"PYTHONPATH": str(site), "HOME": "/nonexistent", "PYTHONDONTWRITEBYTECODE": "1"} | environment
    command = [sys.executable, "-c", textwrap.dedent(script)]
    if os.geteuid() == 0:
        command = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *command]
    done = subprocess.run(command, capture_output=True, text=True, env=env, cwd="/", timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_read_only_install_runs_on_the_cache_compiled_with_it(read_only_copy):
    site = read_only_copy
    script = (
        PROBLEM
        + REPORT
        + """
from robustlqr.layers import robust_lqr
from robustlqr.assessment import worst_case_bound
solution = robust_lqr(A, B, Q, R, D, sigma=0.1)
bound = worst_case_bound(A, B, solution.K, Q, R, D, 0.1)
misses = sum(sum(f.stats.cache_misses.values()) for f in kernels)
print(json.dumps({"file": robustlqr.__file__, "locators": locators, "misses": misses,
                  "K": solution.K.tolist(), "bound": float(bound)}))
"""
    )
    report = run_as_another_user(script, site)
    assert report["file"].startswith(str(site))
    assert report["locators"] == ["_ReadOnlyInTreeLocator"] and report["misses"] == 0  # loaded, not compiled
    exec(PROBLEM, namespace := {})
    here = robust_lqr(*(namespace[k] for k in "ABQRD"), sigma=0.1)
    assert report["K"] == here.K.tolist()


def test_a_read_only_install_without_its_cache_imports_and_would_compile_in_the_process(read_only_copy):
    site = read_only_copy
    for stamp in site.rglob("rlqr-kernels.sha256"):
        os.chmod(stamp.parent, 0o755)
        stamp.unlink()  # the cache is not these sources'
        os.chmod(stamp.parent, 0o555)
    report = run_as_another_user(REPORT + "\nprint(json.dumps({'locators': locators}))", site)
    assert report["locators"] == ["_ProcessLocator"]


def test_without_numbas_jit_the_library_runs_on_its_reference_paths(tmp_path):
    script = (
        PROBLEM
        + """
import json
from robustlqr.layers import robust_lqr
from robustlqr.assessment import worst_case_bound
solution = robust_lqr(A, B, Q, R, D, sigma=0.1)
print(json.dumps({"K": solution.K.tolist(), "cost": float(solution.cost),
                  "bound": float(worst_case_bound(A, B, solution.K, Q, R, D, 0.1))}))
"""
    )
    env = os.environ | {"NUMBA_DISABLE_JIT": "1"}
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True, env=env, timeout=600
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    exec(PROBLEM, namespace := {})
    A, B, Q, R, D = (namespace[k] for k in "ABQRD")
    compiled = robust_lqr(A, B, Q, R, D, sigma=0.1)
    torch.testing.assert_close(
        torch.tensor(report["K"], dtype=torch.float64), compiled.K, rtol=1e-8, atol=1e-10
    )
    assert report["cost"] == pytest.approx(float(compiled.cost), rel=1e-8)
    assert report["bound"] == pytest.approx(float(worst_case_bound(A, B, compiled.K, Q, R, D, 0.1)), rel=1e-6)
