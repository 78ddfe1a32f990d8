"""Batches: many fits submitted together (seeds, layers, settings), followed together."""

import itertools
import json
import math
from collections.abc import Iterable, Sequence
from enum import StrEnum
from typing import Any

from pydantic import BaseModel
from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from app import fit_queue
from app.core.config import Settings
from app.metrics import Metric
from app.models import ACTIVE_STATES, Batch, BatchTag, Fit, FitResult, FitState, Tenant
from app.schemas import BatchCreate, BatchSummary, FitCreate, SummaryRow
from app.services import datasets, fits, queries
from app.services.errors import InvalidError, ServiceError
from app.services.ownership import Lock, owned


class BatchSort(StrEnum):
    OLDEST = "created_at"
    NEWEST = "-created_at"
    NAME = "name"
    NAME_DESCENDING = "-name"


def expand(body: BatchCreate, limit: int) -> list[FitCreate]:
    """The batch's fits: those listed, or one per combination of the sweep's values (in the
    order of the spec's fields), each named for its values unless the spec has a name. A sweep's
    fits leave out the spec's inline trajectories: `create` stores them once for all."""
    if (body.fits is None) == (body.spec is None):
        raise InvalidError("give either fits, or spec with an optional sweep", "fits")
    if body.fits is not None:
        count, field = len(body.fits), "fits"
    else:
        sweep: dict[str, list[Any]] = (
            {name: getattr(body.sweep, name) for name in type(body.sweep).model_fields}
            if body.sweep is not None
            else {}
        )
        sweep = {name: values for name, values in sweep.items() if values is not None}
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
        point = dict(zip(names, values, strict=True))
        if names and body.spec.name is None:
            point["name"] = " ".join(_shown(name, value) for name, value in point.items())[:200]
        try:
            specs.append(FitCreate(**(common | point)))
        except ValueError as error:
            raise InvalidError(f"sweep: {error}", "sweep") from None
    return specs


def _shown(name: str, value: Any) -> str:
    """`name=value`; for an object (the optimizer), each field it was given as `name.field=value`."""
    if isinstance(value, BaseModel):
        return " ".join(
            _shown(f"{name}.{field}", getattr(value, field)) for field in sorted(value.model_fields_set)
        )
    shown = value if isinstance(value, (str, int, float)) else json.dumps(value, separators=(",", ":"))
    return f"{name}={shown}"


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
        mode="json",
        exclude={"spec": {"trajectories"}, "fits": {"__all__": {"trajectories"}}},
        exclude_none=True,
    )
    batch = Batch(
        tenant_id=tenant.id,
        request=request,
        name=body.name,
        notes=body.notes,
        tag_rows=[BatchTag(tag=tag) for tag in body.tags],
    )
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


def owned_batch(session: Session, tenant: Tenant, batch_id: str, lock: Lock | None = None) -> Batch:
    return owned(session, tenant, Batch, batch_id, "batch", lock=lock)


def listing(tenant: Tenant, *, tags: Sequence[str] = (), sort: BatchSort = BatchSort.OLDEST) -> Select[Batch]:
    """The tenant's batches with every given tag, in `sort` order."""
    query = select(Batch).where(Batch.tenant_id == tenant.id)
    if (tagged := queries.with_every_tag(Batch.id, BatchTag.batch_id, BatchTag.tag, tags)) is not None:
        query = query.where(tagged)
    column = Batch.name if sort.removeprefix("-") == "name" else Batch.created_at
    key = column.desc() if sort.startswith("-") else column.asc()
    return query.order_by(key.nulls_last(), Batch.created_at, Batch.id)


def counts_of(session: Session, batch_ids: Sequence[str]) -> dict[str, dict[str, int]]:
    """Each batch's fits counted by state (`state_counts`), in one query."""
    found: dict[str, list[str]] = {batch_id: [] for batch_id in batch_ids}
    rows = session.execute(
        select(Fit.batch_id, Fit.state, func.count())
        .where(Fit.batch_id.in_(batch_ids))
        .group_by(Fit.batch_id, Fit.state)
    )
    for batch_id, state, count in rows:
        found[str(batch_id)] += [state] * count
    return {batch_id: state_counts(states) for batch_id, states in found.items()}


def fits_of(session: Session, batch: Batch) -> list[Fit]:
    """The batch's fits, oldest first, without their tags (`fits.tags_of` reads them)."""
    query = select(Fit).where(Fit.batch_id == batch.id).order_by(Fit.created_at, Fit.id)
    return list(session.scalars(fits.without_tag_objects(query)))


def state_counts(states: Iterable[str]) -> dict[str, int]:
    """How many of the given fit states are each state (every state present, zeros included)."""
    states = list(states)
    return {state.value: states.count(state) for state in FitState}


def _flattened(spec: dict[str, Any]) -> dict[str, Any]:
    """The spec's fields, the optimizer's as optimizer.NAME."""
    flat = {name: value for name, value in spec.items() if name != "optimizer"}
    flat |= {f"optimizer.{name}": value for name, value in (spec.get("optimizer") or {}).items()}
    return flat


def summary(session: Session, batch: Batch, best_by: Metric) -> BatchSummary:
    """One row per fit: the fields its fits differ in, the gain and the final metrics; and the
    fit with the lowest `best_by`."""
    members = fits_of(session, batch)
    results = {
        r.fit_id: r for r in session.scalars(select(FitResult).join(Fit).where(Fit.batch_id == batch.id))
    }
    losses = fits.last_losses(session, [f.id for f in members])
    specs = {f.id: _flattened(f.spec) | {"dataset_id": f.dataset_id} for f in members}
    names = list(dict.fromkeys(name for spec in specs.values() for name in spec))
    swept = [
        name
        for name in names
        if len({json.dumps(spec.get(name), sort_keys=True) for spec in specs.values()}) > 1
    ]
    rows = []
    for fit in members:
        result = results.get(fit.id)
        last = losses.get(fit.id, fits.Losses())
        rows.append(
            SummaryRow(
                fit_id=fit.id,
                name=fit.name,
                state=FitState(fit.state),
                values={name: specs[fit.id].get(name) for name in swept},
                K=result.K if result else None,
                train_loss=last.train_loss,
                validation_loss=last.validation_loss,
                worst_case_cost=result.worst_case_cost if result else None,
                validation_cost=result.validation_cost if result else None,
                spectral_radius=result.spectral_radius if result else None,
                duration_seconds=fits.duration_seconds(fit),
                iterations=fit.iteration,
            )
        )
    ranked = [row for row in rows if getattr(row, best_by) is not None]
    best = min(ranked, key=lambda row: getattr(row, best_by)).fit_id if ranked else None
    return BatchSummary(batch_id=batch.id, swept=swept, best_by=best_by, best_fit_id=best, rows=rows)


def cancel(session: Session, tenant: Tenant, batch_id: str) -> Batch:
    """Cancel every fit of the batch that has not finished (`fit_queue.cancel`)."""
    batch = owned_batch(session, tenant, batch_id)
    for fit in session.scalars(select(Fit).where(Fit.batch_id == batch.id, Fit.state.in_(ACTIVE_STATES))):
        fit_queue.cancel(session, fit)
    session.commit()
    return batch
