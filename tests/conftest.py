import multiprocessing.process
import subprocess
from pathlib import Path

import pytest
import torch

from tests import gradcheck

# The fixtures that run the service as processes: a test using one starts processes.
PROCESS_FIXTURES = {"service", "running", "supervised"}


def pytest_collection_modifyitems(items):
    """A test that starts processes (its own, or through a fixture) is marked `processes`:
    `scripts/test --fast` leaves those out."""
    for item in items:
        if PROCESS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.processes)


# What a test starting one of these programs is marked for: a Python (the service, a worker, the
# CLI, a generator) or a browser, each seconds to start. A short command (`uname`) is not.
STARTED_PROGRAMS = ("python", "rlqr", "chrom")


@pytest.fixture(autouse=True)
def processes_only_where_marked(request, monkeypatch):
    """Any other test that starts such a program fails, so that the fast tier stays without them."""
    if request.node.get_closest_marker("processes") is not None:
        return
    unmarked = f"{request.node.nodeid} starts a process: mark it `processes`"
    popen = subprocess.Popen.__init__

    def checked_popen(self, args, *more, **options):
        program = Path(args if isinstance(args, (str, Path)) else args[0]).name
        if any(name in program for name in STARTED_PROGRAMS):
            raise AssertionError(f"{unmarked} ({program})")
        popen(self, args, *more, **options)

    def refused_process(*args, **options):
        raise AssertionError(f"{unmarked} (multiprocessing)")

    monkeypatch.setattr(subprocess.Popen, "__init__", checked_popen)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", refused_process)


def pytest_sessionfinish(session):
    """Under pytest-xdist, a worker hands the directional derivatives it checked to the controller."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["gradient_errors"] = gradcheck.ERRORS


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    gradcheck.ERRORS.extend(tuple(item) for item in node.workeroutput.get("gradient_errors", []))


def pytest_terminal_summary(terminalreporter):
    if gradcheck.ERRORS:
        worst = max(gradcheck.ERRORS, key=lambda item: item[1])
        terminalreporter.write_line(
            f"largest relative gradient error against finite differences: {worst[1]:.2e} ({worst[0]});"
            f" {len(gradcheck.ERRORS)} directional derivatives checked"
        )


@pytest.fixture
def generator():
    return torch.Generator().manual_seed(1234)
