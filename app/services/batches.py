"""Batches: many fits submitted together (seeds, layers, settings), followed together."""

import itertools
import math
from collections.abc import Iterable

from sqlalchemy import select
from sqlalchemy.orm import Session

from app import queue
from app.core.config import Settings
from app.models import ACTIVE_STATES, Batch, Fit, FitState, Tenant
from app.schemas import BatchCreate, FitCreate
from app.services import datasets, fits
from app.services.errors import InvalidError, ServiceError
from app.services.ownership import owned


def expand(body: BatchCreate, limit: int) -> list[FitCreate]:
    """The batch's fits: those listed, or one per combination of the sweep's values. A sweep's
    fits leave out the spec's inline trajectories: `create` stores them once for all."""
    if (body.fits is None) == (body.spec is None):
        raise InvalidError("give either fits, or spec with an optional sweep", "fits")
    if body.fits is not None:
        count, field = len(body.fits), "fits"
    else:
        sweep = body.sweep or {}
        for name in sweep:
            if name not in FitCreate.model_fields:
                raise InvalidError(f"sweep.{name}: not a field of a fit spec", f"sweep.{name}")
            if name == "trajectories":
                detail = "sweep.trajectories: store each set as a dataset and sweep dataset_id"
                raise InvalidError(detail, "sweep.trajectories")
        count, field = math.prod(len(values) for values in sweep.values()), "sweep"
    # Counted before expanding: a sweep's product can be astronomically large.
    if not 1 <= count <= limit:
        raise InvalidError(f"a batch has 1 to {limit} fits, this one {count}", field)
    if body.fits is not None:
        return body.fits
    assert body.spec is not None  # no fits: a spec (checked above)
    names, specs = list(sweep), []
    common = body.spec.model_dump(exclude={"trajectories"})
    for values in itertools.product(*(sweep[name] for name in names)):
        try:
            specs.append(FitCreate(**(common | dict(zip(names, values, strict=True)))))
        except ValueError as error:
            raise InvalidError(f"sweep: {error}", "sweep") from None
    return specs


def create(
    session: Session, tenant: Tenant, body: BatchCreate, settings: Settings
) -> tuple[Batch, list[str]]:
    """Validate and add (not commit) the batch and its queued fits; (batch, fit ids). A sweep's
    inline trajectories are stored once, as one dataset every fit of the sweep uses (stored per
    fit, 100 points over 6.9 MiB were 1.4 GB and a 50 s write transaction)."""
    specs = expand(body, settings.max_batch_fits)
    fits.ensure_queue_room(session, tenant, settings, adding=len(specs))
    # The request as sent, less its trajectories: those are in the fits' datasets.
    request = body.model_dump(
        mode="json", exclude={"spec": {"trajectories"}, "fits": {"__all__": {"trajectories"}}}
    )
    batch = Batch(tenant_id=tenant.id, request=request)
    session.add(batch)
    session.flush()
    if body.spec is not None and body.spec.trajectories is not None:
        shared = datasets.store(
            session, tenant, "inline trajectories", body.spec.trajectories, None, settings
        )
        for i, spec in enumerate(specs):
            if spec.dataset_id is not None:
                error = InvalidError("give exactly one of dataset_id and trajectories", "dataset_id")
                raise error.within(f"fits[{i}]")
            specs[i] = spec.model_copy(update={"dataset_id": shared.id})
    fit_ids = []
    for i, spec in enumerate(specs):
        try:
            fit_ids.append(fits.queue_fit(session, tenant, spec, settings, batch_id=batch.id).id)
        except ServiceError as error:
            raise error.within(f"fits[{i}]") from None
    return batch, fit_ids


def owned_batch(session: Session, tenant: Tenant, batch_id: str) -> Batch:
    return owned(session, tenant, Batch, batch_id, "batch")


def fits_of(session: Session, batch: Batch) -> list[Fit]:
    return list(session.scalars(select(Fit).where(Fit.batch_id == batch.id).order_by(Fit.created_at, Fit.id)))


def state_counts(states: Iterable[str]) -> dict[str, int]:
    """How many of the given fit states are each state (every state present, zeros included)."""
    states = list(states)
    return {state.value: states.count(state) for state in FitState}


def cancel(session: Session, tenant: Tenant, batch_id: str) -> Batch:
    """Cancel every fit of the batch that has not finished (`queue.cancel`)."""
    batch = owned_batch(session, tenant, batch_id)
    for fit in session.scalars(select(Fit).where(Fit.batch_id == batch.id, Fit.state.in_(ACTIVE_STATES))):
        queue.cancel(session, fit)
    session.commit()
    return batch
