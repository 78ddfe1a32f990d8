"""The fit queue, shared by the API and the workers.

A worker claims the best queued fit (highest priority, then oldest) with one atomic UPDATE,
with it (`claim_group`) the queued fits of its batch that can be trained beside it, holds each
under a lease that its heartbeat renews (so a fit is never taken from a worker that lives,
however long a phase of it lasts), and finishes each in one transaction. Its progress reports
say what each fit is doing; a fit that shows no progress for long while its worker lives is
failed by the watchdog (`fail_stalled`): the worker is stuck.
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
    running --fail_stalled--> failed
"""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from enum import StrEnum
from typing import Any, cast

from sqlalchemy import ColumnElement, case, delete, func, insert, select, update
from sqlalchemy.engine import CursorResult
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import Fit, FitAttempt, FitMetric, FitResult, FitState, WorkerHeartbeat, now


class Verdict(StrEnum):
    """What a progress report tells the worker to do."""

    CONTINUE = "continue"
    CANCEL = "cancel"  # the user asked: finish the fit as cancelled
    LOST = "lost"  # the fit is no longer this worker's: drop it


PREPARING = "preparing"  # a claimed fit's phase until its worker reports another
PHASE_LENGTH = 100  # Fit.phase's column


class AttemptOutcome(StrEnum):
    """How an attempt ended (FitAttempt.outcome): a final state, or one of these two."""

    SUCCEEDED = FitState.SUCCEEDED
    FAILED = FitState.FAILED
    CANCELLED = FitState.CANCELLED
    LEASE_EXPIRED = "lease expired"  # the worker stopped renewing (it died)
    STALLED = "stalled"  # the worker lived but showed no progress (the watchdog failed it)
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
        _end_attempts(session, {fit: AttemptOutcome.LEASE_EXPIRED})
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
        _no_longer_running(fit)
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
    # A new attempt starts the fit afresh: an earlier attempt's progress is not its own.
    session.execute(delete(FitMetric).where(FitMetric.fit_id.in_(claimed)))
    rows = {fit.id: fit for fit in session.scalars(select(Fit).where(Fit.id.in_(claimed)))}
    fits = [rows[fit_id] for fit_id in claimed]  # each claimed in this transaction, as the leader
    session.add_all(
        FitAttempt(fit_id=fit.id, attempt=fit.attempts, worker_id=worker_id, started_at=moment)
        for fit in fits
    )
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
            phase=PREPARING,
            progressed_at=moment,
        )
        .returning(Fit.id)
    )
    return list(taken)


@dataclass(frozen=True)
class Progress:
    """What a worker reports of one of its fits: the iterations run, the metrics not yet
    written, and what it is doing."""

    iteration: int
    metrics: list[dict[str, Any]]
    phase: str


def report_progress(
    session: Session, worker_id: str, lease_seconds: float, progress: Mapping[str, Progress]
) -> dict[str, Verdict]:
    """For each of this worker's fits in `progress` (fit id -> its progress): write it and renew
    its lease, in one transaction. The verdicts say whether each is to go on (LOST: it is no
    longer this worker's, e.g. its lease expired or the watchdog failed it)."""
    write_transaction(session)
    if not progress:
        session.commit()
        return {}
    moment = now()
    renewed = session.execute(
        update(Fit)
        .where(Fit.id.in_(progress), Fit.worker_id == worker_id, Fit.state == FitState.RUNNING)
        .values(
            iteration=case({fit_id: p.iteration for fit_id, p in progress.items()}, value=Fit.id),
            phase=case({fit_id: p.phase[:PHASE_LENGTH] for fit_id, p in progress.items()}, value=Fit.id),
            progressed_at=moment,
            lease_expires_at=moment + timedelta(seconds=lease_seconds),
        )
        .returning(Fit.id, Fit.cancel_requested)
        .execution_options(synchronize_session=False)
    )
    cancel_requested = {fit_id: requested for fit_id, requested in renewed}
    _insert_metrics(session, {fit_id: progress[fit_id].metrics for fit_id in cancel_requested})
    session.commit()
    return {
        fit_id: Verdict.LOST
        if fit_id not in cancel_requested
        else Verdict.CANCEL
        if cancel_requested[fit_id]
        else Verdict.CONTINUE
        for fit_id in progress
    }


def _insert_metrics(session: Session, metrics: Mapping[str, Sequence[Mapping[str, Any]]]) -> None:
    """The metrics of several fits (fit id -> its new rows), in one INSERT."""
    rows = [{"fit_id": fit_id, **m} for fit_id, ms in metrics.items() for m in ms]
    if rows:
        session.execute(insert(FitMetric), rows)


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
    ids = [ending.fit_id for ending in endings]
    fits = {fit.id: fit for fit in session.scalars(select(Fit).where(Fit.id.in_(ids)).with_for_update())}
    ours = [
        ending
        for ending in endings
        if (fit := fits.get(ending.fit_id)) is not None
        and fit.worker_id == worker_id
        and fit.state == FitState.RUNNING
    ]
    with session.no_autoflush:
        _insert_metrics(session, {ending.fit_id: ending.metrics for ending in ours})
        results = [{"fit_id": e.fit_id, **e.result} for e in ours if e.result is not None]
        if results:
            session.execute(insert(FitResult), results)
        _end_attempts(session, {fits[e.fit_id]: AttemptOutcome(e.state) for e in ours})
        moment = now()
        for ending in ours:
            fit = fits[ending.fit_id]
            if ending.result is not None:
                fit.iteration = ending.result["iterations"]
            elif ending.metrics:  # a fit that fails keeps how far it got
                fit.iteration = max(fit.iteration, max(m["iteration"] for m in ending.metrics))
            fit.state, fit.error, fit.finished_at = ending.state, ending.error, moment
            _no_longer_running(fit)
    session.commit()
    written = {ending.fit_id for ending in ours}
    return [fit_id in written for fit_id in ids]


def release(session: Session, fit_id: str, worker_id: str) -> bool:
    """A stopping worker gives its fit back: queued again at once, for any worker to start afresh."""
    write_transaction(session)
    fit = session.get(Fit, fit_id, with_for_update=True)
    if fit is None or fit.worker_id != worker_id or fit.state != FitState.RUNNING:
        session.rollback()
        return False
    _end_attempts(session, {fit: AttemptOutcome.RELEASED})
    fit.state = FitState.QUEUED
    _no_longer_running(fit)
    session.commit()
    return True


def _no_longer_running(fit: Fit) -> None:
    """What only a running fit has: its worker, lease and phase."""
    fit.worker_id, fit.lease_expires_at, fit.phase = None, None, None


def _end_attempts(session: Session, outcomes: Mapping[Fit, AttemptOutcome]) -> None:
    """End each fit's current attempt (the last it started) with its outcome, where it is open."""
    if not outcomes:
        return
    current = {(fit.id, fit.attempts): outcome for fit, outcome in outcomes.items()}
    open_attempts = session.scalars(
        select(FitAttempt).where(
            FitAttempt.fit_id.in_([fit.id for fit in outcomes]), FitAttempt.ended_at.is_(None)
        )
    )
    moment = now()
    for attempt in open_attempts:
        if (outcome := current.get((attempt.fit_id, attempt.attempt))) is not None:
            attempt.ended_at, attempt.outcome = moment, outcome


# A worker not seen for this long is gone for good (SIGKILL, a lost machine): its row is deleted.
FORGET_WORKERS_AFTER = timedelta(days=1)


def heartbeat(session: Session, worker_id: str, lease_seconds: float) -> None:
    """Record that the worker is alive now (its row made the first time) and renew the leases of
    the fits it holds, and forget workers not seen for a day; committed."""
    write_transaction(session)
    seen = now()
    updated = cast(
        CursorResult,
        session.execute(
            update(WorkerHeartbeat).where(WorkerHeartbeat.worker_id == worker_id).values(seen_at=seen)
        ),
    )
    if not updated.rowcount:
        session.add(WorkerHeartbeat(worker_id=worker_id, started_at=seen, seen_at=seen))
    session.execute(
        update(Fit)
        .where(Fit.worker_id == worker_id, Fit.state == FitState.RUNNING)
        .values(lease_expires_at=seen + timedelta(seconds=lease_seconds))
        .execution_options(synchronize_session=False)
    )
    session.execute(delete(WorkerHeartbeat).where(WorkerHeartbeat.seen_at < seen - FORGET_WORKERS_AFTER))
    session.commit()


def fail_stalled(session: Session, stalled_after_seconds: float) -> int:
    """The watchdog: running fits whose worker still renews their lease but has reported no
    progress for `stalled_after_seconds` fail, with what they were doing (their worker is stuck;
    when it comes back, the fit is no longer its own). Committed; how many."""
    write_transaction(session)
    moment = now()
    stalled = session.scalars(
        select(Fit)
        .where(
            Fit.state == FitState.RUNNING,
            Fit.progressed_at < moment - timedelta(seconds=stalled_after_seconds),
        )
        .with_for_update(skip_locked=True)
    ).all()
    _end_attempts(session, dict.fromkeys(stalled, AttemptOutcome.STALLED))
    for fit in stalled:
        assert fit.progressed_at is not None  # selected on it
        quiet = (moment - fit.progressed_at).total_seconds()
        fit.error = (
            f"no progress for {quiet:.0f} s while {fit.phase or PREPARING} (worker {fit.worker_id} lives"
            f" but is stuck; the watchdog fails a fit after {stalled_after_seconds:g} s,"
            " RLQR_FIT_STALL_SECONDS)"
        )
        fit.state, fit.finished_at = FitState.FAILED, moment
        _no_longer_running(fit)
    session.commit()
    return len(stalled)


def signed_off(session: Session, worker_id: str) -> None:
    """The worker stopped as asked: it is no longer counted as seen."""
    session.execute(delete(WorkerHeartbeat).where(WorkerHeartbeat.worker_id == worker_id))
    session.commit()


def workers_seen_since(session: Session, since: datetime) -> int:
    return session.scalar(select(func.count()).where(WorkerHeartbeat.seen_at >= since)) or 0
