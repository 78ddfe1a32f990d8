"""`rlqr serve --with-worker`: the API and one worker, each a child process of this one.

- The worker is restarted whenever it exits without being asked to, after 1 s, then 2, 4, ...
  up to 60 s while it keeps dying; a worker that stayed up a minute resets the delay.
- The API stopping, for any reason (it crashed, or was killed), stops everything: the worker
  is stopped and this process exits, for whoever started it (systemd, Docker) to act on.
- SIGTERM or SIGINT to this process stops both children: SIGTERM to each, SIGKILL to any still
  running after its graceful time. Then this process dies by the signal it was sent, as
  uvicorn does.
- Both children die with this process even if it is SIGKILLed (Linux: see `app.core.processes`).
- Each child leads a process group of its own, which this process owns: whatever a child
  started (the API's uvicorn processes, with `--processes` above 1) is stopped with it, and
  anything of a group left once its leader has ended is stopped too. Before, an API child
  killed outright left its uvicorn processes running and holding the port.

Everything runs in the main thread, signal handlers only setting a flag the loop polls: the
kernel's death signal follows the thread that started a child, and `preexec_fn` is not safe
in a process with threads."""

import logging
import os
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from types import FrameType

from app.core.processes import dies_with

log = logging.getLogger("rlqr.supervisor")

FIRST_RESTART_DELAY_SECONDS = 1.0
MAX_RESTART_DELAY_SECONDS = 60.0
HEALTHY_UPTIME_SECONDS = 60.0  # a worker up this long was healthy: the next restart waits 1 s again
POLL_SECONDS = 0.2


@dataclass(frozen=True)
class Child:
    name: str
    command: Sequence[str]
    graceful_seconds: float  # how long it may take to stop after SIGTERM before it is SIGKILLed


class Supervisor:
    def __init__(self, api: Child, worker: Child, environment: dict[str, str]) -> None:
        self.api, self.worker, self.environment = api, worker, environment
        self.preexec = dies_with(os.getpid())
        self.stop_signal: int | None = None

    def run(self) -> int:
        """Until the API stops or this process is told to: the exit status for this process
        (when told by a signal, this process dies by it instead of returning)."""
        for handled in (signal.SIGTERM, signal.SIGINT):
            signal.signal(handled, self._request_stop)
        api = self._start(self.api)
        worker: subprocess.Popen[bytes] | None = self._start(self.worker)
        worker_started = time.monotonic()
        restart_delay = FIRST_RESTART_DELAY_SECONDS
        restart_at = 0.0
        while self.stop_signal is None and api.poll() is None:
            now = time.monotonic()
            if worker is None and now >= restart_at:
                worker, worker_started = self._start(self.worker), now
            elif worker is not None and worker.poll() is not None:
                uptime = now - worker_started
                if uptime >= HEALTHY_UPTIME_SECONDS:
                    restart_delay = FIRST_RESTART_DELAY_SECONDS
                log.warning(
                    "the worker (pid %d) %s after %.1f s; restarting it in %.0f s",
                    worker.pid,
                    _ending(worker.returncode),
                    uptime,
                    restart_delay,
                )
                worker, restart_at = None, now + restart_delay
                restart_delay = min(2 * restart_delay, MAX_RESTART_DELAY_SECONDS)
            time.sleep(POLL_SECONDS)
        if self.stop_signal is None:
            log.error("the API (pid %d) %s; stopping the worker", api.pid, _ending(api.returncode))
        else:
            log.info("%s: stopping the API and the worker", signal.Signals(self.stop_signal).name)
        self._stop([(api, self.api), *([(worker, self.worker)] if worker is not None else [])])
        for process, child in ((api, self.api), (worker, self.worker)):
            if process is not None:
                _end_group(process.pid, child)
        if self.stop_signal is not None:
            signal.signal(self.stop_signal, signal.SIG_DFL)
            signal.raise_signal(self.stop_signal)
        return 0 if api.returncode == 0 else 1

    def _request_stop(self, signum: int, _frame: FrameType | None) -> None:
        self.stop_signal = signum

    def _start(self, child: Child) -> subprocess.Popen[bytes]:
        process = subprocess.Popen(
            child.command, env=self.environment, preexec_fn=self.preexec, process_group=0
        )
        log.info("started the %s (pid %d)", child.name, process.pid)
        return process

    def _stop(self, running: list[tuple[subprocess.Popen[bytes], Child]]) -> None:
        """SIGTERM to all at once (they stop side by side), SIGKILL to each still running after
        its graceful time."""
        started = time.monotonic()
        for process, _child in running:
            if process.poll() is None:
                process.terminate()
        for process, child in running:
            try:
                process.wait(timeout=max(0.0, started + child.graceful_seconds - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning(
                    "the %s (pid %d) did not stop in %.0f s: killed",
                    child.name,
                    process.pid,
                    child.graceful_seconds,
                )
                process.kill()
                process.wait()


def _end_group(group: int, child: Child) -> None:
    """Whatever is left of the process group `group` (its leader, the child, has ended): SIGTERM
    to all of it, SIGKILL to what still runs after the child's graceful time."""
    if not _signal_group(group, signal.SIGTERM):
        return
    deadline = time.monotonic() + child.graceful_seconds
    while time.monotonic() < deadline:
        time.sleep(POLL_SECONDS)
        if not _signal_group(group, 0):  # 0: only whether any is left
            return
    log.warning(
        "processes of the %s's group %d did not stop in %.0f s: killed",
        child.name,
        group,
        child.graceful_seconds,
    )
    _signal_group(group, signal.SIGKILL)


def _signal_group(group: int, signum: int) -> bool:
    """Whether the group had a process to signal."""
    try:
        os.killpg(group, signum)
    except ProcessLookupError:
        return False
    return True


def _ending(returncode: int) -> str:
    """How a child ended, for the log: "exited with 3", "was killed by SIGKILL"."""
    if returncode < 0:
        return f"was killed by {signal.Signals(-returncode).name}"
    return f"exited with {returncode}"
