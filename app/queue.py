"""The fit queue, shared by the API and the workers.

A worker claims the best queued fit (highest priority, then oldest) with one atomic UPDATE,
holds it under a lease that its progress reports renew, and finishes it in one transaction.
Each of these is a write transaction whose reads must see the state it writes over: on
PostgreSQL the rows are taken FOR UPDATE (the claim's with SKIP LOCKED, so concurrent workers
pass each other instead of waiting); on SQLite, which has one writer at a time, the transaction
takes the write lock at its start (BEGIN IMMEDIATE). That is the only difference between the
two. A fit whose lease ran out (its worker died) goes back to the queue, or fails once it has
lost max_attempts attempts this way.
"""

from datetime import timedelta

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Fit, FitAttempt, FitMetric, FitResult, now

LEASE_EXPIRED = "lease expired"


def requeue_expired(session: Session) -> int:
    """Fits whose worker stopped renewing: back to the queue, or failed once max_attempts
    attempts were lost this way (attempts released by a stopping worker do not count)."""
    write_transaction(session)
    moment = now()
    expired = session.scalars(
        select(Fit)
        .where(Fit.state == "running", Fit.lease_expires_at < moment)
        .with_for_update(skip_locked=True)
    ).all()
    for fit in expired:
        _end_attempt(session, fit, LEASE_EXPIRED)
        lost = session.scalar(
            select(func.count())
            .select_from(FitAttempt)
            .where(FitAttempt.fit_id == fit.id, FitAttempt.outcome == LEASE_EXPIRED)
        )
        if fit.cancel_requested:
            fit.state, fit.finished_at = "cancelled", moment
        elif lost >= fit.max_attempts:
            fit.state, fit.finished_at = "failed", moment
            fit.error = f"the worker stopped reporting (lease expired) on each of {lost} attempts"
        else:
            fit.state = "queued"
        fit.worker_id, fit.lease_expires_at = None, None
    session.commit()
    return len(expired)


def claim(session: Session, worker_id: str, lease_seconds: float) -> Fit | None:
    """Take the next queued fit for `worker_id`, or None if the queue is empty."""
    write_transaction(session)
    moment = now()
    candidate = (
        select(Fit.id)
        .where(Fit.state == "queued")
        .order_by(Fit.priority.desc(), Fit.created_at, Fit.id)
        .limit(1)
        .with_for_update(skip_locked=True)
        .scalar_subquery()
    )
    claimed = session.scalar(
        update(Fit)
        .where(Fit.id == candidate, Fit.state == "queued")
        .values(
            state="running",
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
    session.add(FitAttempt(fit_id=fit.id, attempt=fit.attempts, worker_id=worker_id, started_at=moment))
    session.commit()
    return fit


def report_progress(
    session: Session, fit_id: str, worker_id: str, lease_seconds: float, iteration: int, metrics: list[dict]
) -> str:
    """Write progress and new metrics and renew the lease. Returns "continue", "cancel" (asked
    for) or "lost" (the fit is no longer this worker's: its lease expired and it moved on)."""
    write_transaction(session)
    moment = now()
    renewed = session.execute(
        update(Fit)
        .where(Fit.id == fit_id, Fit.worker_id == worker_id, Fit.state == "running")
        .values(iteration=iteration, lease_expires_at=moment + timedelta(seconds=lease_seconds))
    ).rowcount
    if not renewed:
        session.rollback()
        return "lost"
    session.add_all(FitMetric(fit_id=fit_id, **m) for m in metrics)
    cancel = session.scalar(select(Fit.cancel_requested).where(Fit.id == fit_id))
    session.commit()
    return "cancel" if cancel else "continue"


def finish(
    session: Session,
    fit_id: str,
    worker_id: str,
    state: str,
    error: str | None = None,
    result: dict | None = None,
    metrics=(),
) -> bool:
    """End this worker's attempt: succeeded (with the result), failed or cancelled, in one
    transaction. False if the fit was no longer this worker's."""
    write_transaction(session)
    fit = session.get(Fit, fit_id, with_for_update=True)
    if fit is None or fit.worker_id != worker_id or fit.state != "running":
        session.rollback()
        return False
    session.add_all(FitMetric(fit_id=fit_id, **m) for m in metrics)
    if result is not None:
        session.add(FitResult(fit_id=fit_id, **result))
        fit.iteration = result["iterations"]
    _end_attempt(session, fit, state)
    fit.state, fit.error, fit.finished_at = state, error, now()
    fit.worker_id, fit.lease_expires_at = None, None
    session.commit()
    return True


def release(session: Session, fit_id: str, worker_id: str) -> bool:
    """A stopping worker gives its fit back: queued again at once, for any worker to start afresh."""
    write_transaction(session)
    fit = session.get(Fit, fit_id, with_for_update=True)
    if fit is None or fit.worker_id != worker_id or fit.state != "running":
        session.rollback()
        return False
    _end_attempt(session, fit, "released")
    fit.state, fit.worker_id, fit.lease_expires_at = "queued", None, None
    session.commit()
    return True


def _end_attempt(session: Session, fit: Fit, outcome: str) -> None:
    attempt = session.get(FitAttempt, (fit.id, fit.attempts))
    if attempt is not None and attempt.ended_at is None:
        attempt.ended_at, attempt.outcome = now(), outcome
