"""A tenant sees only its own objects."""

from typing import TypeVar

from sqlalchemy.orm import Session

from app.models import Batch, Dataset, Evaluation, Fit, Tenant
from app.services.errors import NotFoundError

# What a tenant owns.
Owned = TypeVar("Owned", Dataset, Fit, Batch, Evaluation)


def owned(
    session: Session, tenant: Tenant, model: type[Owned], object_id: str, label: str, field: str | None = None
) -> Owned:
    """The tenant's object of this id; another tenant's, or none, is not found alike. `field`
    names the request field the id came from, if it did not come from the path."""
    found = session.get(model, object_id)
    if found is None or found.tenant_id != tenant.id:
        raise NotFoundError(f"no {label} {object_id}", field)
    return found
