"""Child processes that die with their parent, however it dies (SIGKILL, the OOM killer).

Two ways, for two kinds of parent:

- `dies_with`: the kernel's notice (Linux's PR_SET_PDEATHSIG). It costs nothing and cannot be
  missed, and SIGTERM, not SIGKILL, lets a worker still give its fit back and an API still
  drain. But it follows the *thread* that started the child, not the process: for a parent
  that starts its children from its main thread (the supervisor of `rlqr serve --with-worker`).
- `exit_when_orphaned`: the child polls its parent's pid from a thread of its own. For
  children started from whatever thread the parent runs in (a process pool grows from the
  thread that submits to it, an event loop that an embedding may run in a short-lived thread).
"""

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
# Set by `rlqr serve` when uvicorn runs the API in several processes of its own: their parent's
# pid, for each to exit when that parent is gone (`exit_when_orphaned`). Else a `serve` killed
# outright left them running, holding the port.
SERVE_PID_VARIABLE = "RLQR_SERVE_PID"


def dies_with(parent: int) -> Callable[[], None] | None:
    """A function that, run in a child of `parent` (as `preexec_fn`, or first thing in a
    spawned interpreter), has the kernel send the child SIGTERM when `parent` dies. None where
    there is no prctl (not Linux): there a parent killed outright leaves its children running."""
    if not sys.platform.startswith("linux"):
        return None
    libc = ctypes.CDLL(None, use_errno=True)  # loaded now: after a fork only the call is made

    def set_death_signal() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before prctl: no signal would ever come
            os._exit(1)

    return set_death_signal


def exit_when_orphaned(parent: int, poll_seconds: float = 1.0) -> None:
    """Run in a child of `parent`: a daemon thread that ends this process, within
    `poll_seconds`, once `parent` is no longer its parent (it died: the child was re-parented)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_seconds)
        os._exit(1)

    threading.Thread(target=watch, name="exit-when-orphaned", daemon=True).start()
