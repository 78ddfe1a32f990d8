"""Fits: queued here, run by the worker (worker/), read back here."""

import io
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import Row, Select, bindparam, delete, func, select
from sqlalchemy.orm import Session, raiseload

from app import fit_queue, queue_wakeup
from app.core.config import Settings
from app.models import (
    ACTIVE_STATES,
    TERMINAL_STATES,
    Batch,
    BatchTag,
    Fit,
    FitMetric,
    FitResult,
    FitState,
    FitTag,
    Tenant,
)
from app.schemas import ControllerOut, FitCreate, LabelsUpdate
from app.services import datasets, queries
from app.services.errors import ConflictError, InvalidError, NotFoundError, QueueFullError
from app.services.ownership import Lock, owned
from app.services.pyplot_lock import log_scale, one_at_a_time
from robustlqr.imitation import SpecError, group_key
from robustlqr.imitation.spec import check_planned_steps
from robustlqr.params import Layer


def owned_fit(
    session: Session, tenant: Tenant, fit_id: str, field: str | None = None, lock: Lock | None = None
) -> Fit:
    return owned(session, tenant, Fit, fit_id, "fit", field, lock)


def ensure_queue_room(session: Session, tenant: Tenant, settings: Settings, adding: int) -> None:
    """Refuse fits beyond the tenant's cap on fits queued or running at once."""
    active = session.scalar(
        select(func.count()).where(Fit.tenant_id == tenant.id, Fit.state.in_(ACTIVE_STATES))
    )
    assert active is not None  # a count always has its row
    cap = settings.max_active_fits_per_tenant
    if active + adding > cap:
        detail = (
            f"{active} fits are queued or running and {adding} more would pass this tenant's cap of {cap}"
        )
        raise QueueFullError(detail, settings.queue_full_retry_after_seconds)


def queue_fit(
    session: Session, tenant: Tenant, body: FitCreate, settings: Settings, batch_id: str | None = None
) -> Fit:
    """Check the body's spec against its data's n and m and add (not commit) a queued fit. The
    spec was validated alone as the body was read; this is the one check against the data, and
    the worker runs the spec stored here."""
    if (body.dataset_id is None) == (body.trajectories is None):
        raise InvalidError("give exactly one of dataset_id and trajectories", "dataset_id")
    if body.dataset_id is not None:
        # Shared: a deletion of the dataset waits for this fit to be queued (and refuses then).
        dataset = datasets.owned_dataset(session, tenant, body.dataset_id, field="dataset_id", lock="share")
    else:
        assert body.trajectories is not None  # exactly one of the two (checked above)
        dataset = datasets.store(session, tenant, "inline trajectories", body.trajectories, None, settings)
    spec = body.fit_spec()
    try:
        spec.check_dimensions(dataset.n, dataset.m)
        check_planned_steps(spec, max(dataset.lengths))
    except SpecError as error:
        raise InvalidError(str(error), error.field, title="Invalid fit spec") from None
    if spec.action_delay >= max(dataset.lengths):
        raise InvalidError(
            f"action_delay: {spec.action_delay} steps, but the longest trajectory has"
            f" {max(dataset.lengths)}: no state would have an action to pair with",
            "action_delay",
            title="Invalid fit spec",
        )
    fit = Fit(
        tenant_id=tenant.id,
        dataset_id=dataset.id,
        batch_id=batch_id,
        group_key=None if batch_id is None else group_key(spec),
        spec=spec.model_dump(mode="json"),
        layer=spec.layer,
        priority=body.priority,
        max_attempts=settings.max_attempts,
        total=spec.iterations,
        name=body.name,
        notes=body.notes,
        tag_rows=[FitTag(tag=tag) for tag in body.tags],
    )
    session.add(fit)
    session.flush()
    queue_wakeup.announce(session)
    return fit


@dataclass(frozen=True)
class FitSelection:
    """Which of a tenant's fits a listing holds, and in which order: those with each column value
    given, every tag and every filter (`queries.where`), in `sort` order (`queries.ordered`). Read
    once from a request (the API's parameters, the dashboard's form) and passed whole to
    `listing`, so that every reader of fits filters them the same way."""

    state: FitState | None = None
    layer: Layer | None = None
    dataset_id: str | None = None
    batch_id: str | None = None
    tags: tuple[str, ...] = ()
    filters: tuple[str, ...] = ()
    sort: str = "created_at"


def listing(tenant: Tenant, selection: FitSelection) -> Select[Fit]:
    """The tenant's fits that `selection` holds, in its order."""
    query = select(Fit).where(Fit.tenant_id == tenant.id)
    for column, value in (
        ("state", selection.state),
        ("layer", selection.layer),
        ("dataset_id", selection.dataset_id),
        ("batch_id", selection.batch_id),
    ):
        if value is not None:
            query = query.where(getattr(Fit, column) == value)
    if (tagged := queries.with_every_tag(Fit.id, FitTag.fit_id, FitTag.tag, selection.tags)) is not None:
        query = query.where(tagged)
    return queries.ordered(query.where(*queries.where(selection.filters)), selection.sort)


def without_tag_objects(query: Select[Fit]) -> Select[Fit]:
    """The query's fits loaded without their tag rows as objects (touching `Fit.tags` then
    raises): for a listing, which reads the tags with `tags_of`. A page of 50 fits built 100 tag
    objects besides the 50 fits, about 1 ms of a request that took 2.7 ms before tags."""
    return query.options(raiseload(Fit.tag_rows))


def tags_of(session: Session, fit_ids: Sequence[str]) -> dict[str, list[str]]:
    """Each fit's tags, sorted (every fit given is a key), in one query of plain rows."""
    found: dict[str, list[str]] = {fit_id: [] for fit_id in fit_ids}
    rows = session.execute(
        select(FitTag.fit_id, FitTag.tag).where(FitTag.fit_id.in_(fit_ids)).order_by(FitTag.tag)
    )
    for fit_id, tag in rows:
        found[fit_id].append(tag)
    return found


def relabel(session: Session, labelled: Fit | Batch, update: LabelsUpdate) -> None:
    """Replace the labels `update` gives (`model_fields_set`); the caller commits."""
    given = update.model_fields_set
    if "name" in given:
        labelled.name = update.name
    if "notes" in given and update.notes is not None:
        labelled.notes = update.notes
    if "tags" in given and update.tags is not None:
        if isinstance(labelled, Fit):
            labelled.tag_rows = [FitTag(tag=tag) for tag in update.tags]
        else:
            labelled.tag_rows = [BatchTag(tag=tag) for tag in update.tags]


def duration_seconds(fit: Fit) -> float | None:
    """How long its last attempt ran, once it has finished."""
    if fit.started_at is None or fit.finished_at is None:
        return None
    return (fit.finished_at - fit.started_at).total_seconds()


def cancel(session: Session, tenant: Tenant, fit_id: str) -> Fit:
    """`fit_queue.cancel`; a fit that has finished is refused (409)."""
    fit = owned_fit(session, tenant, fit_id)
    if fit.state in TERMINAL_STATES:
        raise ConflictError(f"the fit has already {fit.state}: there is nothing to cancel")
    fit_queue.cancel(session, fit)
    session.commit()
    return fit


def remove(session: Session, tenant: Tenant, fit_id: str) -> None:
    """Delete a fit that is not running, with its result and metrics."""
    fit = owned_fit(session, tenant, fit_id, lock="update")
    if fit.state == FitState.RUNNING:
        raise ConflictError("the fit is running: cancel it first")
    session.execute(delete(Fit).where(Fit.id == fit_id))
    session.commit()


# Built once (the query clients poll hardest): the fit's state and its result, in one query
# that reads columns, not objects.
_fits, _results = Fit.__table__, FitResult.__table__
CONTROLLER_OF_FIT = (
    select(
        _fits.c.state,
        _fits.c.layer,
        _results.c.fit_id.label("result_id"),
        _results.c.K,
        _results.c.parameters,
        _results.c.worst_case_cost,
        _results.c.spectral_radius,
        _results.c.validation_cost,
        _results.c.warnings,
        _results.c.diagnostics,
        _results.c.partial,
    )
    .select_from(_fits.outerjoin(_results))
    .where(_fits.c.id == bindparam("fit_id"), _fits.c.tenant_id == bindparam("tenant_id"))
)


def controller(session: Session, tenant: Tenant, fit_id: str) -> Row:
    """The fit's state, layer and result columns (CONTROLLER_OF_FIT), once it has a controller:
    succeeded, or cancelled after it ran (a partial one)."""
    row = session.connection().execute(CONTROLLER_OF_FIT, {"fit_id": fit_id, "tenant_id": tenant.id}).first()
    if row is None:
        raise NotFoundError(f"no fit {fit_id}")
    if row.result_id is None:
        raise ConflictError(
            f"the fit is {row.state}: a controller exists once it has succeeded (or, partial, once"
            " it was cancelled while running)"
        )
    return row


DIAGNOSTIC_FIELDS = (
    "action_error",
    "action_error_on",
    "baselines",
    "identification",
    "uncertainty_radius",
    "relative_uncertainty_radius",
    "D_shrink_factor",
    "started_from",
    "robustness",
    "backoffs",
    "data_checks",
    "best_iteration",
    "steps_shortened",
    "steps_rejected",
)


def controller_out(row: Row, fit_id: str) -> ControllerOut:
    """The controller of a `controller` row; diagnostics are null for results stored before
    they existed."""
    p, diagnostics = row.parameters, row.diagnostics or {}
    return ControllerOut(
        fit_id=fit_id,
        layer=row.layer,
        partial=row.partial,
        K=row.K,
        A_bar=p["A_bar"],
        B_bar=p["B_bar"],
        D=p.get("D"),
        sigma=p.get("sigma"),
        Q=p["Q"],
        R=p["R"],
        worst_case_cost=row.worst_case_cost,
        spectral_radius=row.spectral_radius,
        validation_cost=row.validation_cost,
        warnings=row.warnings,
        **{name: diagnostics.get(name) for name in DIAGNOSTIC_FIELDS},
    )


def metrics(session: Session, fit_id: str, after: int | None = None) -> list[FitMetric]:
    """The fit's metrics rows (those after iteration `after`, if given), in order."""
    query = select(FitMetric).where(FitMetric.fit_id == fit_id)
    if after is not None:
        query = query.where(FitMetric.iteration > after)
    return list(session.scalars(query.order_by(FitMetric.iteration)))


@dataclass(frozen=True)
class Losses:
    """A fit's last metrics row: its iteration and losses (None before the first)."""

    iteration: int | None = None
    train_loss: float | None = None
    validation_loss: float | None = None


def last_losses(session: Session, fit_ids: Sequence[str]) -> dict[str, Losses]:
    """Each fit's last metrics row (fits without one are left out)."""
    if not fit_ids:
        return {}
    last = (
        select(FitMetric.fit_id, func.max(FitMetric.iteration).label("iteration"))
        .where(FitMetric.fit_id.in_(fit_ids))
        .group_by(FitMetric.fit_id)
        .subquery()
    )
    rows = session.execute(
        select(FitMetric.fit_id, FitMetric.iteration, FitMetric.train_loss, FitMetric.validation_loss).join(
            last, (FitMetric.fit_id == last.c.fit_id) & (FitMetric.iteration == last.c.iteration)
        )
    )
    return {row.fit_id: Losses(row.iteration, row.train_loss, row.validation_loss) for row in rows}


def progress_since(session: Session, fit_id: str, seen: int) -> tuple[dict, list[dict]]:
    """The fit's state now ({"state": "deleted"} if it is gone) and its losses after iteration `seen`."""
    fit = session.get(Fit, fit_id)
    if fit is None:
        return {"state": "deleted"}, []
    losses = [
        {"iteration": r.iteration, "train_loss": r.train_loss, "validation_loss": r.validation_loss}
        for r in metrics(session, fit_id, after=seen)
    ]
    state = {
        "state": fit.state,
        "iteration": fit.iteration,
        "total": fit.total,
        "phase": fit.phase,
        "error": fit.error,
    }
    return state, losses


@one_at_a_time
def loss_plot(fit: Fit, rows: list[FitMetric]) -> bytes:
    """The loss curves as a PNG: training and validation imitation loss per iteration."""
    import matplotlib.pyplot as plt  # with the Agg backend: every plot is drawn `one_at_a_time`

    figure, axis = plt.subplots(figsize=(6, 3.5))
    iterations = [r.iteration for r in rows]
    axis.plot(iterations, [r.train_loss for r in rows], label="training loss")
    validation = [(r.iteration, r.validation_loss) for r in rows if r.validation_loss is not None]
    if validation:
        axis.plot(*zip(*validation, strict=True), label="validation loss")
    if rows and min(r.train_loss for r in rows) > 0:
        log_scale(axis)
    axis.set_xlabel("iteration")
    axis.set_title(f"{fit.id} ({fit.layer}, {fit.state})", fontsize=9)
    axis.legend()
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()
