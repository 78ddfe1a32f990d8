"""The fit queue, shared by the API and the workers.

A worker claims the best queued fit (highest priority, then oldest) with one atomic UPDATE,
holds it under a lease that its progress reports renew, and finishes it in one transaction.
Each of these is a write transaction whose reads must see the state it writes over: on
PostgreSQL the rows are taken FOR UPDATE (the claim's with SKIP LOCKED, so concurrent workers
pass each other instead of waiting); on SQLite, which has one writer at a time, the transaction
takes the write lock at its start (BEGIN IMMEDIATE). That is the only difference between the
two. A fit whose lease ran out (its worker died) goes back to the queue, or fails once it has
lost max_attempts attempts this way.

Every change of a fit's state is made here:

    queued  --claim-->  running  --finish-->  succeeded | failed | cancelled
    queued  --cancel--> cancelled             running --cancel--> (asked; the worker finishes it)
    running --release / requeue_expired--> queued       running --requeue_expired--> failed
"""

from collections.abc import Iterable
from datetime import timedelta
from enum import StrEnum
from typing import Any, cast

from sqlalchemy import CursorResult, delete, func, select, update
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Fit, FitAttempt, FitMetric, FitResult, FitState, now


class Verdict(StrEnum):
    """What a progress report tells the worker to do."""

    CONTINUE = "continue"
    CANCEL = "cancel"  # the user asked: finish the fit as cancelled
    LOST = "lost"  # the fit is no longer this worker's: drop it


class AttemptOutcome(StrEnum):
    """How an attempt ended (FitAttempt.outcome): a final state, or one of these two."""

    SUCCEEDED = FitState.SUCCEEDED
    FAILED = FitState.FAILED
    CANCELLED = FitState.CANCELLED
    LEASE_EXPIRED = "lease expired"  # the worker stopped renewing (it died)
    RELEASED = "released"  # a stopping worker gave the fit back


def cancel(session: Session, fit: Fit) -> None:
    """A queued fit is cancelled at once; a running one is asked to stop (its worker ends it as
    cancelled within an iteration); a finished one stays as it is. The caller commits."""
    if fit.state == FitState.QUEUED:
        fit.state, fit.finished_at = FitState.CANCELLED, now()
    elif fit.state == FitState.RUNNING:
        fit.cancel_requested = True


def requeue_expired(session: Session) -> int:
    """Fits whose worker stopped renewing: back to the queue, or failed once max_attempts
    attempts were lost this way (attempts released by a stopping worker do not count)."""
    write_transaction(session)
    moment = now()
    expired = session.scalars(
        select(Fit)
        .where(Fit.state == FitState.RUNNING, Fit.lease_expires_at < moment)
        .with_for_update(skip_locked=True)
    ).all()
    for fit in expired:
        _end_attempt(session, fit, AttemptOutcome.LEASE_EXPIRED)
        lost = session.scalar(
            select(func.count())
            .select_from(FitAttempt)
            .where(FitAttempt.fit_id == fit.id, FitAttempt.outcome == AttemptOutcome.LEASE_EXPIRED)
        )
        assert lost is not None  # a count always has its row
        if fit.cancel_requested:
            fit.state, fit.finished_at = FitState.CANCELLED, moment
        elif lost >= fit.max_attempts:
            fit.state, fit.finished_at = FitState.FAILED, moment
            fit.error = f"the worker stopped reporting (lease expired) on each of {lost} attempts"
        else:
            fit.state = FitState.QUEUED
        fit.worker_id, fit.lease_expires_at = None, None
    session.commit()
    return len(expired)


def claim(session: Session, worker_id: str, lease_seconds: float) -> Fit | None:
    """Take the next queued fit for `worker_id`, or None if the queue is empty."""
    write_transaction(session)
    moment = now()
    candidate = (
        select(Fit.id)
        .where(Fit.state == FitState.QUEUED)
        .order_by(Fit.priority.desc(), Fit.created_at, Fit.id)
        .limit(1)
        .with_for_update(skip_locked=True)
        .scalar_subquery()
    )
    claimed = session.scalar(
        update(Fit)
        .where(Fit.id == candidate, Fit.state == FitState.QUEUED)
        .values(
            state=FitState.RUNNING,
            attempts=Fit.attempts + 1,
            worker_id=worker_id,
            lease_expires_at=moment + timedelta(seconds=lease_seconds),
            started_at=moment,
            iteration=0,
        )
        .returning(Fit.id)
    )
    if claimed is None:
        session.commit()
        return None
    # A new attempt starts the fit afresh: an earlier attempt's progress is not its own.
    session.execute(delete(FitMetric).where(FitMetric.fit_id == claimed))
    fit = session.get(Fit, claimed)
    assert fit is not None  # claimed in this transaction, which holds the write lock on its row
    session.add(FitAttempt(fit_id=fit.id, attempt=fit.attempts, worker_id=worker_id, started_at=moment))
    session.commit()
    return fit


def report_progress(
    session: Session, fit_id: str, worker_id: str, lease_seconds: float, iteration: int, metrics: list[dict]
) -> Verdict:
    """Write progress and new metrics and renew the lease; the verdict says whether to go on
    (LOST: the lease expired and the fit moved on without this worker)."""
    write_transaction(session)
    moment = now()
    renewed = cast(
        CursorResult[Any],  # what an UPDATE's execution returns
        session.execute(
            update(Fit)
            .where(Fit.id == fit_id, Fit.worker_id == worker_id, Fit.state == FitState.RUNNING)
            .values(iteration=iteration, lease_expires_at=moment + timedelta(seconds=lease_seconds))
        ),
    ).rowcount
    if not renewed:
        session.rollback()
        return Verdict.LOST
    session.add_all(FitMetric(fit_id=fit_id, **m) for m in metrics)
    cancel_requested = session.scalar(select(Fit.cancel_requested).where(Fit.id == fit_id))
    session.commit()
    return Verdict.CANCEL if cancel_requested else Verdict.CONTINUE


def finish(
    session: Session,
    fit_id: str,
    worker_id: str,
    state: FitState,
    error: str | None = None,
    result: dict | None = None,
    metrics: Iterable[dict[str, Any]] = (),
) -> bool:
    """End this worker's attempt: succeeded (with the result), failed or cancelled, in one
    transaction. False if the fit was no longer this worker's."""
    write_transaction(session)
    fit = session.get(Fit, fit_id, with_for_update=True)
    if fit is None or fit.worker_id != worker_id or fit.state != FitState.RUNNING:
        session.rollback()
        return False
    metrics = list(metrics)
    session.add_all(FitMetric(fit_id=fit_id, **m) for m in metrics)
    if result is not None:
        session.add(FitResult(fit_id=fit_id, **result))
        fit.iteration = result["iterations"]
    elif metrics:  # a fit that fails keeps how far it got
        fit.iteration = max(fit.iteration, max(m["iteration"] for m in metrics))
    _end_attempt(session, fit, AttemptOutcome(state))
    fit.state, fit.error, fit.finished_at = state, error, now()
    fit.worker_id, fit.lease_expires_at = None, None
    session.commit()
    return True


def release(session: Session, fit_id: str, worker_id: str) -> bool:
    """A stopping worker gives its fit back: queued again at once, for any worker to start afresh."""
    write_transaction(session)
    fit = session.get(Fit, fit_id, with_for_update=True)
    if fit is None or fit.worker_id != worker_id or fit.state != FitState.RUNNING:
        session.rollback()
        return False
    _end_attempt(session, fit, AttemptOutcome.RELEASED)
    fit.state, fit.worker_id, fit.lease_expires_at = FitState.QUEUED, None, None
    session.commit()
    return True


def _end_attempt(session: Session, fit: Fit, outcome: AttemptOutcome) -> None:
    attempt = session.get(FitAttempt, (fit.id, fit.attempts))
    if attempt is not None and attempt.ended_at is None:
        attempt.ended_at, attempt.outcome = now(), outcome
