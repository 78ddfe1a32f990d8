"""Request dependencies: the caller (bearer key and database), the settings.

An API route is `async def` and does its database work in one call, `caller.run(work)`, which
runs `work(session, tenant)` in the thread pool after authenticating the key. One trip to the
thread pool per request: FastAPI runs each sync dependency, each sync route and the validation
of a sync route's response in a thread of its own, and on this service's hot read routes those
trips cost more than the queries (measured: benchmarks/load.py, docs/performance.md)."""

import asyncio
import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, TypeVar, get_origin

from fastapi import Depends, Request, params
from fastapi.concurrency import run_in_threadpool
from fastapi.dependencies.models import Dependant
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from app.api.limits import RequestRate
from app.api.problems import Problem
from app.core.config import Settings
from app.core.security import tenant_for_key
from app.db import Database, Interruptible, StatementsStoppedError
from app.models import Tenant

bearer = HTTPBearer(auto_error=False)
CHALLENGE = {"WWW-Authenticate": "Bearer"}
Result = TypeVar("Result")


@dataclass(frozen=True)
class Caller:
    """Whoever sent the request: their bearer key, checked only when `run` is called."""

    key: str
    database: Database
    request_rate: RequestRate
    request: Request

    async def run(self, work: Callable[[Session, Tenant], Result], writes: bool = False) -> Result:
        """`work(session, tenant)` in the thread pool, with a new session and the key's tenant
        (401 if the key is not valid, 429 past the tenant's request rate). The session is
        closed afterwards; `work` commits what it writes, and if it `writes`, its transaction
        is a write transaction from the start (`Database.write_session`). A GET's statements
        are stopped if its client leaves before they end (`_until_the_client_leaves`)."""
        if writes or self.request.method != "GET":
            return await run_in_threadpool(self._authenticated, work, writes, None)
        statements = Interruptible()
        answer = asyncio.ensure_future(run_in_threadpool(self._authenticated, work, writes, statements))
        leaving = asyncio.ensure_future(self._until_the_client_leaves())
        await asyncio.wait({answer, leaving}, return_when=asyncio.FIRST_COMPLETED)
        if leaving.done():
            await run_in_threadpool(statements.interrupt)  # PostgreSQL's cancel is a round trip
        leaving.cancel()
        try:
            return await answer
        except StatementsStoppedError:
            raise Problem(499, "Client closed request", "the client left before the answer") from None
        except OperationalError:
            if statements.interrupted:
                raise Problem(499, "Client closed request", "the client left before the answer") from None
            raise

    async def _until_the_client_leaves(self) -> None:
        """Returns when the client has gone. A GET's body (none) was read with its head, so
        what comes next from the server is the disconnect (or, with the answer sent, its end)."""
        while (await self.request.receive())["type"] != "http.disconnect":
            pass

    def _authenticated(
        self, work: Callable[[Session, Tenant], Result], writes: bool, statements: Interruptible | None
    ) -> Result:
        with self.database.write_session() if writes else self.database.session() as session:
            with statements.held(session) if statements is not None else contextlib.nullcontext():
                tenant = tenant_for_key(session, self.key)
                if tenant is None:
                    raise Problem(401, "Unauthorized", "the key is not valid", headers=CHALLENGE)
                self.request_rate.check(tenant)
                return work(session, tenant)


async def current_caller(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> Caller:
    if credentials is None:
        raise Problem(
            401, "Unauthorized", "an Authorization: Bearer <key> header is required", headers=CHALLENGE
        )
    state = request.app.state
    return Caller(credentials.credentials, state.database, state.request_rate, request)


# Dependencies that do no I/O are `async def`: FastAPI runs them on the event loop.
async def request_settings(request: Request) -> Settings:
    return request.app.state.settings


def query_parameter_names(dependant: Dependant, repeatable: bool = False) -> set[str]:
    """The operation's query parameters (only the lists, which may be given more than once, if
    `repeatable`)."""
    names = {
        parameter.alias
        for parameter in dependant.query_params
        if not repeatable or get_origin(parameter.field_info.annotation) is list
    }
    for dependency in dependant.dependencies:
        names |= query_parameter_names(dependency, repeatable)
    return names


async def no_nul_characters(request: Request) -> None:
    """A NUL character in any path or query value, each of a repeated one included, is refused:
    PostgreSQL's text cannot hold one (the API's operations and the dashboard's pages)."""
    for name, value in [*request.query_params.multi_items(), *request.path_params.items()]:
        if "\x00" in str(value):
            raise Problem(422, "Invalid request", f"{name} contains a NUL character", name)


async def checked_parameters(request: Request) -> None:
    """A query parameter the operation does not declare is refused, as unknown body fields are:
    a misspelt filter (`?stat=failed`) would otherwise silently return everything. So is one
    given twice (`?state=queued&state=failed` would otherwise mean only the last) unless it is
    a list (`?tag=a&tag=b`), and a NUL character (`no_nul_characters`)."""
    dependant = request.scope["route"].dependant
    declared, lists = query_parameter_names(dependant), query_parameter_names(dependant, repeatable=True)
    for name in request.query_params:
        if name not in declared:
            raise Problem(422, "Invalid request", f"unknown query parameter {name!r}", name)
        if len(given := request.query_params.getlist(name)) > 1 and name not in lists:
            raise Problem(422, "Invalid request", f"query parameter {name!r} given {len(given)} times", name)
    await no_nul_characters(request)
    await _check_form_fields(request)


async def _check_form_fields(request: Request) -> None:
    """The same rules for the fields of a form the operation reads (an upload): none unknown,
    none twice (the last of two files would silently win), and a file field that is a file
    part, with a filename (without one, the part is a plain text field)."""
    body = request.scope["route"].dependant.body_params
    if (
        not body
        or request.headers.get("content-type", "").split(";")[0].strip().lower() != "multipart/form-data"
    ):
        return
    form = await request.form()  # FastAPI has parsed it already: this is its cached copy
    declared = {parameter.alias: parameter for parameter in body}
    for name in form:
        if name not in declared:
            raise Problem(422, "Invalid request", f"unknown form field {name!r}", name)
        if len(given := form.getlist(name)) > 1:
            raise Problem(422, "Invalid request", f"form field {name!r} given {len(given)} times", name)
        if isinstance(declared[name].field_info, params.File) and isinstance(form[name], str):
            detail = f"{name} must be a file part, with a filename (a part without one is a text field)"
            raise Problem(422, "Invalid request", detail, name)


CallerDep = Annotated[Caller, Depends(current_caller)]
SettingsDep = Annotated[Settings, Depends(request_settings)]
