"""Request dependencies: a database session, and the tenant behind the bearer key."""

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from fastapi.dependencies.models import Dependant
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from app.api.problems import Problem
from app.core.config import Settings
from app.core.security import tenant_for_key
from app.models import Tenant

bearer = HTTPBearer(auto_error=False)


def get_session(request: Request) -> Iterator[Session]:
    with request.app.state.database.session() as session:
        yield session


# Dependencies that do no I/O are `async def`: FastAPI runs them on the event loop instead of
# sending each to the thread pool (a thread hop per dependency per request, measurable under load).
async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def query_parameter_names(dependant: Dependant) -> set[str]:
    names = {parameter.alias for parameter in dependant.query_params}
    for dependency in dependant.dependencies:
        names |= query_parameter_names(dependency)
    return names


async def checked_parameters(request: Request) -> None:
    """A query parameter the operation does not declare is refused, as unknown body fields are:
    a misspelt filter (`?stat=failed`) would otherwise silently return everything. So is one
    given twice (`?state=queued&state=failed` would otherwise mean only the last), and a NUL
    character in a path or query value (PostgreSQL's text cannot hold one)."""
    declared = query_parameter_names(request.scope["route"].dependant)
    for name in request.query_params:
        if name not in declared:
            raise Problem(422, "Invalid request", f"unknown query parameter {name!r}", name)
        if len(given := request.query_params.getlist(name)) > 1:  # every parameter here is one value
            raise Problem(422, "Invalid request", f"query parameter {name!r} given {len(given)} times", name)
    for name, value in [*request.query_params.items(), *request.path_params.items()]:
        if "\x00" in str(value):
            raise Problem(422, "Invalid request", f"{name} contains a NUL character", name)


SessionDep = Annotated[Session, Depends(get_session)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def current_tenant(
    request: Request,
    session: SessionDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> Tenant:
    challenge = {"WWW-Authenticate": "Bearer"}
    if credentials is None:
        raise Problem(
            401, "Unauthorized", "an Authorization: Bearer <key> header is required", headers=challenge
        )
    tenant = tenant_for_key(session, credentials.credentials)
    if tenant is None:
        raise Problem(401, "Unauthorized", "the key is not valid", headers=challenge)
    request.app.state.request_rate.check(tenant)
    return tenant


TenantDep = Annotated[Tenant, Depends(current_tenant)]


def owned(session: Session, tenant: Tenant, model, object_id: str, label: str, field: str | None = None):
    """The tenant's object of this id; another tenant's, or none, is a 404 alike. `field` names
    the body field the id came from, if it did not come from the path."""
    found = session.get(model, object_id)
    if found is None or found.tenant_id != tenant.id:
        raise Problem(404, "Not found", f"no {label} {object_id}", field)
    return found
