"""The worker loop: claim a fit and the fits of its batch that can be trained beside it
(`fit_queue.claim_group`, at most `group_size`), run them with `robustlqr.imitation.fit_group`
and callbacks that report progress (at most about once a second: the iterations, and what the
fits are doing between them) and honour each fit's cancellation; store each result as its fit
ends. A heartbeat from a thread of its own renews the leases of the fits it holds, however long
a phase lasts, and runs the watchdog over every worker's fits (`fit_queue.fail_stalled`)."""

import contextlib
import gc
import itertools
import logging
import math
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
from sqlalchemy import select
from sqlalchemy.exc import DBAPIError, OperationalError

from app import fit_queue
from app.core.config import Settings
from app.db import Database
from app.fit_queue import AttemptOutcome, Verdict
from app.models import Dataset, DatasetTrajectory, Fit, FitResult, FitState
from app.queue_wakeup import Waiter
from robustlqr import F64
from robustlqr.errors import PROCESS_EXITS
from robustlqr.imitation import (
    FitInterruptedError,
    FitOutcome,
    FitSpec,
    IterationReport,
    Trajectory,
    UncertainSystem,
    fit_group,
    listening,
    warm_up,
)

log = logging.getLogger("rlqr.worker")
MAX_BACKOFF_SECONDS = 10.0
TRAINING = "training"  # the fits' phase once their iterations report
T = TypeVar("T")


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


def _finite(value: float | None) -> float | None:
    return value if value is None or math.isfinite(value) else None


def _json_finite(value: Any) -> Any:
    """Non-finite numbers as None (JSON, and PostgreSQL's json, have no infinity)."""
    if isinstance(value, float):
        return _finite(value)
    if isinstance(value, dict):
        return {k: _json_finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_finite(v) for v in value]
    return value


@dataclass(frozen=True)
class Claimed:
    """What a group of claimed fits runs on: each fit's spec (those still there), their one
    dataset's trajectories and its ground truth."""

    specs: dict[str, FitSpec]
    trajectories: list[Trajectory]
    truth: UncertainSystem | None


def load(database: Database, fit_ids: list[str]) -> Claimed:
    """The claimed fits (claim_group gives fits of one dataset); a fit deleted since its claim,
    with its dataset or alone, is left out (run_group logs it)."""
    with database.session() as session:
        rows = [row for fit_id in fit_ids if (row := session.get(Fit, fit_id)) is not None]
        dataset = session.get(Dataset, rows[0].dataset_id) if rows else None
        if dataset is None:
            return Claimed({}, [], None)
        trajectories = [
            Trajectory(torch.tensor(t.states, dtype=F64), torch.tensor(t.actions, dtype=F64))
            for t in session.scalars(
                select(DatasetTrajectory)
                .where(DatasetTrajectory.dataset_id == dataset.id)
                .order_by(DatasetTrajectory.position)
            )
        ]
        truth = dataset.ground_truth
        # The specs that queue_fit validated (alone and against this dataset's n and m) and stored:
        # read back into the model the engine takes, validated again only because they crossed the
        # database as JSON.
        specs = {row.id: FitSpec.model_validate(row.spec) for row in rows if row.dataset_id == dataset.id}
    system = None
    if truth is not None:
        n, m = dataset.n, dataset.m
        system = UncertainSystem(
            A_bar=torch.tensor(truth["A_bar"], dtype=F64),
            B_bar=torch.tensor(truth["B_bar"], dtype=F64),
            D=torch.tensor(truth["D"], dtype=F64),
            sigma=float(truth["sigma"]),
            Q=torch.tensor(truth["Q"], dtype=F64) if truth.get("Q") else torch.eye(n, dtype=F64),
            R=torch.tensor(truth["R"], dtype=F64) if truth.get("R") else torch.eye(m, dtype=F64),
            K=torch.tensor(truth["K"], dtype=F64) if truth.get("K") else None,
        )
    return Claimed(specs, trajectories, system)


def retrying(operation: Callable[[], T], stopping: threading.Event, what: str) -> T:
    """`operation()`, retried with growing pauses while the database is busy or unreachable."""
    for attempt in itertools.count():
        try:
            return operation()
        except OperationalError as error:
            delay = min(MAX_BACKOFF_SECONDS, 0.25 * 2**attempt)
            log.warning("%s: database unavailable (%s); retrying in %.2f s", what, error.orig, delay)
            if stopping.wait(delay) and attempt >= 3:
                raise
    raise AssertionError("unreachable: itertools.count() never ends")


class ProgressReports:
    """The callbacks of a group of fits: each keeps its fit's metrics and, at most once per
    `progress_interval_seconds`, all the group's open fits are written (their iterations,
    metrics and phase) in one transaction (`fit_queue.report_progress`); a fit is asked to stop
    once its verdict is not CONTINUE or the worker is stopping. `phase` listens to the phases
    outside the iterations (`robustlqr.imitation.listening`), which are the whole group's."""

    def __init__(
        self,
        database: Database,
        settings: Settings,
        fit_ids: list[str],
        worker_id: str,
        stopping: threading.Event,
    ) -> None:
        self.database, self.settings, self.worker_id, self.stopping = database, settings, worker_id, stopping
        self.pending: dict[str, list[dict]] = {fit_id: [] for fit_id in fit_ids}
        self.iteration = dict.fromkeys(fit_ids, 0)
        self.phase = fit_queue.PREPARING
        self.verdicts = dict.fromkeys(fit_ids, Verdict.CONTINUE)
        self.open = set(fit_ids)  # claimed and not yet ended
        self.last_written = time.monotonic()

    def callback(self, fit_id: str) -> Callable[[IterationReport], bool]:
        def report(report: IterationReport) -> bool:
            self.pending[fit_id].append(
                {
                    "iteration": report.iteration,
                    "train_loss": report.train_loss,
                    "validation_loss": _finite(report.validation_loss),
                    # JSON (and PostgreSQL's json) has no infinity or NaN: such a number is left out.
                    "model_losses": {k: v for k, v in report.model_losses.items() if math.isfinite(v)},
                }
            )
            self.iteration[fit_id] = report.iteration
            self.phase = TRAINING
            self.write_if_due()
            return self.verdicts[fit_id] != Verdict.CONTINUE or self.stopping.is_set()

        return report

    def listen(self, phase: str) -> bool:
        """The group is doing `phase` (outside its iterations); True: stop (the worker is)."""
        self.phase = phase
        self.write_if_due()
        return self.stopping.is_set()

    def write_if_due(self) -> None:
        if self.open and time.monotonic() - self.last_written >= self.settings.progress_interval_seconds:
            self.write()

    def write(self) -> None:
        progress = {
            fit_id: fit_queue.Progress(self.iteration[fit_id], self.pending[fit_id], self.phase)
            for fit_id in self.open
        }
        try:
            with self.database.session() as session:
                verdicts = fit_queue.report_progress(
                    session, self.worker_id, self.settings.lease_seconds, progress
                )
            self.verdicts.update(verdicts)
            for fit_id in progress:
                self.pending[fit_id] = []
        except OperationalError as error:  # kept for the next report; the fits go on
            log.warning("fits %s: progress not saved (%s)", ", ".join(sorted(progress)), error.orig)
        self.last_written = time.monotonic()


# The FitResult columns the outcome's record fills: all but the key, the diagnostics (gathered
# below) and partial (the caller's).
RESULT_COLUMNS = tuple(
    column.name
    for column in FitResult.__table__.columns
    if column.name not in ("fit_id", "diagnostics", "partial")
)


def stored_result(result: FitOutcome) -> dict:
    """The FitResult row's values: JSON-ready, non-finite numbers as None."""
    record = _json_finite(result.as_dict())
    diagnostics = {name: record[name] for name in result.diagnostics()}
    return {name: record[name] for name in RESULT_COLUMNS} | {"diagnostics": diagnostics}


def run_group(
    database: Database, settings: Settings, fit_ids: list[str], worker_id: str, stopping: threading.Event
) -> dict[str, str]:
    """Run claimed fits to their end, side by side (`robustlqr.imitation.fit_group`), each
    stored as soon as it ends; returns, for the log, the state each ended in, "released" (the
    worker is stopping: the fit goes back to the queue at once) or "lost" (no longer this
    worker's)."""
    claimed = load(database, fit_ids)
    ended: dict[str, str] = {}
    for fit_id in fit_ids:
        if fit_id not in claimed.specs:
            log.info("fit %s: deleted since it was claimed", fit_id)
            ended[fit_id] = Verdict.LOST
    if not claimed.specs:
        return ended
    ids = list(claimed.specs)
    reports = ProgressReports(database, settings, ids, worker_id, stopping)

    def on_outcomes(outcomes: Sequence[tuple[int, FitOutcome | Exception]]) -> None:
        endings = []
        for i, outcome in outcomes:
            fit_id = ids[i]
            reports.open.discard(fit_id)
            decided = _ending(database, fit_id, worker_id, claimed.specs[fit_id], outcome, reports, stopping)
            if isinstance(decided, fit_queue.Ending):
                endings.append(decided)
            else:
                ended[fit_id] = decided
        if endings:
            ended.update(_store(database, worker_id, endings, stopping))
        reports.write_if_due()  # the others' leases

    try:
        with listening(reports.listen):
            fit_group(
                list(claimed.specs.values()),
                claimed.trajectories,
                ground_truth=claimed.truth,
                callbacks=[reports.callback(fit_id) for fit_id in ids],
                threads=settings.worker_threads,
                on_outcomes=on_outcomes,
            )
    except DBAPIError:
        raise  # storing a fit failed (the database is away): the leases run out, the fits are retried
    except FitInterruptedError as stopped:  # the worker is stopping: the fits left go back to the queue
        log.info("fits %s: stopped while %s", ", ".join(sorted(reports.open)), stopped)
        for fit_id in sorted(reports.open):
            ended[fit_id] = _released(database, fit_id, worker_id, stopping)
    except PROCESS_EXITS:
        raise
    except BaseException as error:  # noqa: B036
        # Not a fit's own failure (fit_group hands those over), or a native crash the library
        # did not see (a BaseException, which passes `except Exception`): all that are left fail.
        log.exception("fits %s failed", ", ".join(reports.open))
        failure = error if isinstance(error, Exception) else RuntimeError(f"{type(error).__name__}: {error}")
        on_outcomes([(ids.index(fit_id), failure) for fit_id in sorted(reports.open)])
    return ended


def _released(database: Database, fit_id: str, worker_id: str, stopping: threading.Event) -> str:
    """A stopping worker gives the fit back, to the queue at once."""

    def release() -> bool:
        with database.session() as session:
            return fit_queue.release(session, fit_id, worker_id)

    return AttemptOutcome.RELEASED if retrying(release, stopping, f"fit {fit_id}") else Verdict.LOST


def _ending(
    database: Database,
    fit_id: str,
    worker_id: str,
    spec: FitSpec,
    outcome: FitOutcome | Exception,
    reports: ProgressReports,
    stopping: threading.Event,
) -> fit_queue.Ending | str:
    """How one fit ends: failed, cancelled (with its partial controller) or succeeded, to be
    stored (`_store`); or lost (no longer this worker's), or released (the worker is stopping
    before its last iteration: given back here)."""
    metrics = tuple(reports.pending[fit_id])
    if isinstance(outcome, Exception):  # the fit's failure, recorded for the user; the worker goes on
        log.warning("fit %s failed: %s", fit_id, outcome)
        return fit_queue.Ending(fit_id, FitState.FAILED, error=str(outcome), metrics=metrics)
    verdict = reports.verdicts[fit_id]
    if verdict == Verdict.LOST:
        return Verdict.LOST
    if verdict == Verdict.CANCEL:
        # What it had learned when it stopped (the best iterate so far), kept as a partial controller.
        partial = stored_result(outcome) | {"partial": True}
        return fit_queue.Ending(fit_id, FitState.CANCELLED, result=partial, metrics=metrics)
    if stopping.is_set() and outcome.iterations < spec.iterations:
        return _released(database, fit_id, worker_id, stopping)
    return fit_queue.Ending(fit_id, FitState.SUCCEEDED, result=stored_result(outcome), metrics=metrics)


def _store(
    database: Database, worker_id: str, endings: list[fit_queue.Ending], stopping: threading.Event
) -> dict[str, str]:
    """The endings of fits that ended together, in one transaction (`fit_queue.finish_all`);
    each fit's state for the log ("lost" where it was no longer this worker's). A result the
    database refuses for good (not a database that is away: that goes up, and the leases run
    out) is said so: its fit fails with why, instead of the lease running out on every attempt
    as if its workers had died; the others are stored."""

    def write(batch: list[fit_queue.Ending]) -> list[bool]:
        def transaction() -> list[bool]:
            with database.session() as session:
                return fit_queue.finish_all(session, worker_id, batch)

        return retrying(transaction, stopping, f"fits {', '.join(e.fit_id for e in batch)}")

    try:
        written = write(endings)
    except DBAPIError as error:
        if isinstance(error, OperationalError):
            raise
        if len(endings) > 1:  # which one: each alone
            return {k: v for e in endings for k, v in _store(database, worker_id, [e], stopping).items()}
        (refused,) = endings
        log.exception("fit %s: its result could not be stored", refused.fit_id)
        why = f"the result could not be stored: {error.orig}"
        failed = fit_queue.Ending(refused.fit_id, FitState.FAILED, error=why, metrics=refused.metrics)
        written, endings = write([failed]), [failed]
    return {e.fit_id: e.state if stored else Verdict.LOST for e, stored in zip(endings, written, strict=True)}


def run_worker(settings: Settings, poll_seconds: float = 0.5, once: bool = False) -> None:
    """Claim and run fits until SIGTERM / SIGINT (or, with once, until the queue is empty). On
    SIGTERM a running fit stops within one iteration and goes back to the queue."""
    database = Database.from_settings(settings)
    worker_id = worker_name()
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda _signal, _frame: stopping.set())
    signal.signal(signal.SIGINT, lambda _signal, _frame: stopping.set())
    log.info("worker %s on %s", worker_id, settings.database_url.split("@")[-1])
    started = time.monotonic()
    warm_up(progress=lambda words: log.info("worker %s: %s", worker_id, words))
    # What start-up built (some 460,000 objects: torch, numba, SQLAlchemy) lives as long as the
    # process. Frozen, the garbage collector no longer walks it: a full collection took 0.15 s
    # here, and one that fell inside a group of 64 small fits made it take 0.75 s, not 0.5.
    gc.collect()
    gc.freeze()
    log.info("worker %s ready (warmed up in %.1f s)", worker_id, time.monotonic() - started)
    waiter = Waiter(settings.database_url)
    beating = threading.Thread(target=_beat, args=(database, settings, worker_id, stopping), daemon=True)
    beating.start()
    try:
        _claim_and_run(database, settings, worker_id, stopping, waiter, poll_seconds, once)
    finally:
        stopping.set()
        beating.join(timeout=settings.database_busy_timeout_seconds + 1)
        waiter.close()
        with contextlib.suppress(OperationalError), database.session() as session:
            fit_queue.signed_off(session, worker_id)


def _beat(database: Database, settings: Settings, worker_id: str, stopping: threading.Event) -> None:
    """The worker's heartbeat (`fit_queue.heartbeat`: it lives, and its fits' leases renewed)
    and the watchdog (`fit_queue.fail_stalled`) every `worker_heartbeat_seconds` until it stops:
    from a thread of its own, so that a phase of minutes neither makes the worker look gone nor
    loses its fits to another."""
    while True:
        try:
            with database.session() as session:
                fit_queue.heartbeat(session, worker_id, settings.lease_seconds)
            with database.session() as session:
                if stalled := fit_queue.fail_stalled(session, settings.fit_stall_seconds):
                    quiet = settings.fit_stall_seconds
                    log.warning("watchdog: %d fits failed, no progress for %g s", stalled, quiet)
        except OperationalError as error:
            log.warning("heartbeat not written: database unavailable (%s)", error.orig)
        if stopping.wait(settings.worker_heartbeat_seconds):
            return


def _claim_and_run(
    database: Database,
    settings: Settings,
    worker_id: str,
    stopping: threading.Event,
    waiter: Waiter,
    poll_seconds: float,
    once: bool,
) -> None:
    while not stopping.is_set():

        def next_fits() -> list[Fit]:
            with database.session() as session:
                fit_queue.requeue_expired(session)
                return fit_queue.claim_group(session, worker_id, settings.lease_seconds, settings.group_size)

        try:
            claimed = retrying(next_fits, stopping, "claim")
        except OperationalError:
            break  # stopping while the database is away
        if not claimed:
            if once:
                return
            waiter.wait(poll_seconds, stopping)  # woken as fits are queued
            continue
        fit_ids = [fit.id for fit in claimed]
        try:
            outcomes = run_group(database, settings, fit_ids, worker_id, stopping)
        except Exception:  # e.g. the database went away for good: the leases run out, the fits are retried
            log.exception("fits %s: the worker could not finish them", ", ".join(fit_ids))
            continue
        for fit_id, outcome in outcomes.items():
            log.info("fit %s: %s", fit_id, outcome)
