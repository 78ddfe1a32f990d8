"""The worker loop: claim, run `robustlqr.imitation.fit` with a callback that reports progress
(at most about once a second), renews the lease and honours cancellation; store the result."""

import itertools
import logging
import math
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any, TypeVar

import torch
from sqlalchemy import select
from sqlalchemy.exc import DBAPIError, OperationalError

from app import fit_queue
from app.core.config import Settings
from app.db import Database
from app.fit_queue import AttemptOutcome, Verdict
from app.models import Dataset, DatasetTrajectory, Fit, FitResult, FitState
from robustlqr import F64
from robustlqr.imitation import (
    FitOutcome,
    FitSpec,
    IterationReport,
    Trajectory,
    UncertainSystem,
    fit,
    warm_up,
)

log = logging.getLogger("rlqr.worker")
MAX_BACKOFF_SECONDS = 10.0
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


def load(database: Database, fit_id: str) -> tuple[FitSpec, list[Trajectory], UncertainSystem | None]:
    with database.session() as session:
        # Deleted with its dataset since it was claimed: run_worker logs it and goes on.
        row = session.get(Fit, fit_id)
        if row is None:
            raise LookupError(f"fit {fit_id} no longer exists")
        dataset = session.get(Dataset, row.dataset_id)
        if dataset is None:
            raise LookupError(f"fit {fit_id}: its dataset {row.dataset_id} no longer exists")
        trajectories = [
            Trajectory(torch.tensor(t.states, dtype=F64), torch.tensor(t.actions, dtype=F64))
            for t in session.scalars(
                select(DatasetTrajectory)
                .where(DatasetTrajectory.dataset_id == dataset.id)
                .order_by(DatasetTrajectory.position)
            )
        ]
        truth = dataset.ground_truth
        # The spec that queue_fit validated (alone and against this dataset's n and m) and stored:
        # read back into the model the engine takes, validated again only because it crossed the
        # database as JSON.
        spec = FitSpec.model_validate(row.spec)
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
    return spec, trajectories, system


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
    """The fit's callback: keeps each iteration's metrics and, at most once per
    `progress_interval_seconds`, writes them and renews the lease (`fit_queue.report_progress`);
    asks the fit to stop once the queue's verdict is not CONTINUE or the worker is stopping."""

    def __init__(
        self, database: Database, settings: Settings, fit_id: str, worker_id: str, stopping: threading.Event
    ) -> None:
        self.database, self.settings, self.fit_id, self.worker_id = database, settings, fit_id, worker_id
        self.stopping = stopping
        self.pending: list[dict] = []
        self.last_written = time.monotonic()
        self.verdict = Verdict.CONTINUE

    def __call__(self, report: IterationReport) -> bool:
        self.pending.append(
            {
                "iteration": report.iteration,
                "train_loss": report.train_loss,
                "validation_loss": _finite(report.validation_loss),
                # JSON (and PostgreSQL's json) has no infinity or NaN: such a number is left out.
                "model_losses": {k: v for k, v in report.model_losses.items() if math.isfinite(v)},
            }
        )
        if time.monotonic() - self.last_written >= self.settings.progress_interval_seconds:
            self._write(report.iteration)
        return self.verdict != Verdict.CONTINUE or self.stopping.is_set()

    def _write(self, iteration: int) -> None:
        try:
            with self.database.session() as session:
                self.verdict = fit_queue.report_progress(
                    session, self.fit_id, self.worker_id, self.settings.lease_seconds, iteration, self.pending
                )
            self.pending.clear()
        except OperationalError as error:  # kept for the next report; the fit goes on
            log.warning("fit %s: progress not saved (%s)", self.fit_id, error.orig)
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


def run_one(
    database: Database, settings: Settings, fit_id: str, worker_id: str, stopping: threading.Event
) -> str:
    """Run one claimed fit to its end; returns, for the log, the state it ended in, "released"
    (the worker is stopping: the fit goes back to the queue at once) or "lost" (no longer this
    worker's)."""
    spec, trajectories, system = load(database, fit_id)
    reports = ProgressReports(database, settings, fit_id, worker_id, stopping)

    def end(state: FitState, **outcome: Any) -> bool:
        def write() -> bool:
            with database.session() as session:
                return fit_queue.finish(session, fit_id, worker_id, state, metrics=reports.pending, **outcome)

        return retrying(write, stopping, f"fit {fit_id}")

    try:
        result = fit(
            spec, trajectories, ground_truth=system, callback=reports, threads=settings.worker_threads
        )
    except Exception as error:  # the fit's failure, recorded for the user; the worker goes on
        log.warning("fit %s failed: %s", fit_id, error)
        end(FitState.FAILED, error=str(error))
        return FitState.FAILED
    if reports.verdict == Verdict.LOST:
        return Verdict.LOST
    if reports.verdict == Verdict.CANCEL:
        # What it had learned when it stopped (the best iterate so far), kept as a partial controller.
        end(FitState.CANCELLED, result=stored_result(result) | {"partial": True})
        return FitState.CANCELLED
    if stopping.is_set() and result.iterations < spec.iterations:

        def release() -> bool:
            with database.session() as session:
                return fit_queue.release(session, fit_id, worker_id)

        retrying(release, stopping, f"fit {fit_id}")
        return AttemptOutcome.RELEASED
    try:
        stored = end(FitState.SUCCEEDED, result=stored_result(result))
    except DBAPIError as error:
        if isinstance(error, OperationalError):
            raise  # the database is away (the worker was told to stop meanwhile): retried later
        # The database refuses this result for good: said so, instead of the lease running out on
        # every attempt and the fit failing as if its workers had died.
        log.exception("fit %s: its result could not be stored", fit_id)
        end(FitState.FAILED, error=f"the result could not be stored: {error.orig}")
        return FitState.FAILED
    return FitState.SUCCEEDED if stored else Verdict.LOST


def run_worker(settings: Settings, poll_seconds: float = 0.5, once: bool = False) -> None:
    """Claim and run fits until SIGTERM / SIGINT (or, with once, until the queue is empty). On
    SIGTERM a running fit stops within one iteration and goes back to the queue."""
    database = Database.from_settings(settings)
    worker_id = worker_name()
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda _signal, _frame: stopping.set())
    signal.signal(signal.SIGINT, lambda _signal, _frame: stopping.set())
    log.info("worker %s on %s", worker_id, settings.database_url.split("@")[-1])
    warm_up()
    while not stopping.is_set():

        def next_fit() -> Fit | None:
            with database.session() as session:
                fit_queue.requeue_expired(session)
                return fit_queue.claim(session, worker_id, settings.lease_seconds)

        try:
            claimed = retrying(next_fit, stopping, "claim")
        except OperationalError:
            break  # stopping while the database is away
        if claimed is None:
            if once:
                return
            stopping.wait(poll_seconds)
            continue
        try:
            outcome = run_one(database, settings, claimed.id, worker_id, stopping)
        except Exception:  # e.g. the database went away for good: the lease runs out, the fit is retried
            log.exception("fit %s: the worker could not finish it", claimed.id)
            continue
        log.info("fit %s: %s", claimed.id, outcome)
