"""The fit queue, shared by the API and the workers.

A worker claims the best queued fit (highest priority, then oldest) with one atomic UPDATE,
with it (`claim_group`) the queued fits of its batch that can be trained beside it, holds each
under a lease that its progress reports renew, and finishes each in one transaction.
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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from enum import StrEnum
from typing import Any, cast

from sqlalchemy import ColumnElement, CursorResult, delete, func, select, update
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
    claimed = claim_group(session, worker_id, lease_seconds, size=1)
    return claimed[0] if claimed else None


def claim_group(session: Session, worker_id: str, lease_seconds: float, size: int) -> list[Fit]:
    """Take the next queued fit for `worker_id` and, up to `size` in all, the queued fits of its
    batch that can be trained with it (the same dataset and group key) at its priority, oldest
    first; [] if the queue is empty. Each is claimed as if alone: its own attempt, its lease."""
    write_transaction(session)
    moment = now()
    first = (
        select(Fit.id)
        .where(Fit.state == FitState.QUEUED)
        .order_by(Fit.priority.desc(), Fit.created_at, Fit.id)
        .limit(1)
        .with_for_update(skip_locked=True)
        .scalar_subquery()
    )
    claimed = _take(session, worker_id, lease_seconds, moment, Fit.id == first)
    if not claimed:
        session.commit()
        return []
    leader = session.get(Fit, claimed[0])
    assert leader is not None  # claimed in this transaction, which holds the write lock on its row
    if size > 1 and leader.batch_id is not None and leader.group_key is not None:
        mates = (
            select(Fit.id)
            .where(
                Fit.state == FitState.QUEUED,
                Fit.batch_id == leader.batch_id,
                Fit.dataset_id == leader.dataset_id,
                Fit.group_key == leader.group_key,
                # Not a fit the queue would take after other batches' fits of higher priority.
                Fit.priority == leader.priority,
            )
            .order_by(Fit.priority.desc(), Fit.created_at, Fit.id)
            .limit(size - 1)
            .with_for_update(skip_locked=True)
        )
        ids = list(session.scalars(mates))
        if ids:
            claimed += _take(session, worker_id, lease_seconds, moment, Fit.id.in_(ids))
    fits = []
    for fit_id in claimed:
        # A new attempt starts the fit afresh: an earlier attempt's progress is not its own.
        session.execute(delete(FitMetric).where(FitMetric.fit_id == fit_id))
        fit = session.get(Fit, fit_id)
        assert fit is not None  # as the leader
        session.add(FitAttempt(fit_id=fit.id, attempt=fit.attempts, worker_id=worker_id, started_at=moment))
        fits.append(fit)
    session.commit()
    return fits


def _take(
    session: Session, worker_id: str, lease_seconds: float, moment: datetime, which: ColumnElement[bool]
) -> list[str]:
    """Set the queued fits `which` selects running for `worker_id`: one UPDATE; their ids."""
    taken = session.scalars(
        update(Fit)
        .where(which, Fit.state == FitState.QUEUED)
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
    return list(taken)


def report_progress(
    session: Session, worker_id: str, lease_seconds: float, progress: Mapping[str, tuple[int, list[dict]]]
) -> dict[str, Verdict]:
    """For each of this worker's fits in `progress` (fit id -> its iteration and new metrics):
    write them and renew its lease, in one transaction. The verdicts say whether each is to go on
    (LOST: its lease expired and it moved on without this worker)."""
    write_transaction(session)
    moment = now()
    verdicts = {}
    for fit_id, (iteration, metrics) in progress.items():
        renewed = cast(
            CursorResult[Any],  # what an UPDATE's execution returns
            session.execute(
                update(Fit)
                .where(Fit.id == fit_id, Fit.worker_id == worker_id, Fit.state == FitState.RUNNING)
                .values(iteration=iteration, lease_expires_at=moment + timedelta(seconds=lease_seconds))
            ),
        ).rowcount
        if not renewed:
            verdicts[fit_id] = Verdict.LOST
            continue
        session.add_all(FitMetric(fit_id=fit_id, **m) for m in metrics)
        cancel_requested = session.scalar(select(Fit.cancel_requested).where(Fit.id == fit_id))
        verdicts[fit_id] = Verdict.CANCEL if cancel_requested else Verdict.CONTINUE
    session.commit()
    return verdicts


@dataclass(frozen=True)
class Ending:
    """How one fit's attempt ends (`finish_all`): its state, and the error or the result, with
    the metrics not yet written."""

    fit_id: str
    state: FitState
    error: str | None = None
    result: dict | None = None
    metrics: tuple[dict[str, Any], ...] = ()


def finish_all(session: Session, worker_id: str, endings: Sequence[Ending]) -> list[bool]:
    """End this worker's attempts at the fits of `endings` (one fit, or those of a group that
    ended together): succeeded (with the result), failed or cancelled, in one transaction; per
    fit, False if it was no longer this worker's (and nothing of it written)."""
    write_transaction(session)
    written = []
    for ending in endings:
        fit = session.get(Fit, ending.fit_id, with_for_update=True)
        if fit is None or fit.worker_id != worker_id or fit.state != FitState.RUNNING:
            written.append(False)
            continue
        session.add_all(FitMetric(fit_id=fit.id, **m) for m in ending.metrics)
        if ending.result is not None:
            session.add(FitResult(fit_id=fit.id, **ending.result))
            fit.iteration = ending.result["iterations"]
        elif ending.metrics:  # a fit that fails keeps how far it got
            fit.iteration = max(fit.iteration, max(m["iteration"] for m in ending.metrics))
        _end_attempt(session, fit, AttemptOutcome(ending.state))
        fit.state, fit.error, fit.finished_at = ending.state, ending.error, now()
        fit.worker_id, fit.lease_expires_at = None, None
        written.append(True)
    session.commit()
    return written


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
