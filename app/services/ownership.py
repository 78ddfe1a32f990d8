"""A tenant sees only its own objects."""

from typing import Literal, TypeVar

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Batch, Dataset, Evaluation, Fit, Tenant
from app.services.errors import NotFoundError

# What a tenant owns.
Owned = TypeVar("Owned", Dataset, Fit, Batch, Evaluation)


Lock = Literal["share", "update"]


def owned(
    session: Session,
    tenant: Tenant,
    model: type[Owned],
    object_id: str,
    label: str,
    field: str | None = None,
    lock: Lock | None = None,
) -> Owned:
    """The tenant's object of this id; another tenant's, or none, is not found alike. `field`
    names the request field the id came from, if it did not come from the path.

    `lock`, on PostgreSQL, holds its row until the transaction ends: "share" against its change
    or deletion (a fit added to a dataset), "update" against any other lock (a change, a
    deletion). A request that waited on another's lock reads the row as that one left it, or
    finds it gone (404): without the locks two racing requests both answered success (a fit
    queued on a dataset deleted meanwhile, then gone with it) or met the database's error (a
    500). SQLite needs none: its writers take turns, whole transactions at a time."""
    if lock is None:
        found = session.get(model, object_id)
    else:
        query = select(model).where(model.id == object_id).with_for_update(read=lock == "share")
        found = session.scalars(query.execution_options(populate_existing=True)).one_or_none()
    if found is None or found.tenant_id != tenant.id:
        raise NotFoundError(f"no {label} {object_id}", field)
    return found
