"""Who sent a dashboard request (the `Visitor`: the browser's cookies, its session checked only
when its work runs), how that work runs (as an API caller's, `app.api.deps.Caller`), and
`form_action`, the one way a signed-in tenant's form is handled."""

import secrets
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, NoReturn, TypeAlias, TypeVar

from fastapi import Cookie, Depends, Form, Request, Response
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import delete
from sqlalchemy.orm import Session

from app.api.limits import RequestRate
from app.api.problems import Problem
from app.core.security import active_key, digest, tenant_for_key_id
from app.dashboard.pages import (
    CSRF_COOKIE,
    SESSION_COOKIE,
    SESSION_LIFETIME,
    redirect,
    session_csrf_token,
    to_sign_in,
)
from app.db import Database
from app.models import DashboardSession, Tenant, now
from app.services.errors import ServiceError

Result = TypeVar("Result")
Work: TypeAlias = Callable[[Session, Tenant], Result]
CsrfField = Annotated[str, Form(alias="csrf")]


@dataclass(frozen=True)
class Visitor:
    """A browser: the token of its session (checked only when its work runs) and its CSRF token."""

    session_token: str | None
    csrf_token: str | None
    database: Database
    request_rate: RequestRate

    async def run(self, work: Work[Result], writes: bool = False) -> Result:
        """`work(session, tenant)` in the thread pool, as `Caller.run` runs it, the tenant that
        of the signed-in session: signed out is a 401 (the images, the event stream, the forms)."""
        return await run_in_threadpool(self._for_tenant, work, writes, _unauthorized)

    async def page(self, view: Work[Response], signed_out: Callable[[], Response] = to_sign_in) -> Response:
        """The page `view(session, tenant)` renders, in the thread pool; signed out,
        `signed_out()` (by default the browser is sent to sign in)."""
        return await run_in_threadpool(self._for_tenant, view, False, signed_out)

    def tenant(self, session: Session) -> Tenant | None:
        """The session's tenant; None if there is none, it expired, or its key was revoked."""
        if not self.session_token:
            return None
        signed_in = session.get(DashboardSession, digest(self.session_token))
        if signed_in is None or signed_in.expires_at < now():
            return None
        # `revoke_key` deletes a key's sessions as it revokes it; checking the key here as well
        # keeps a session from outliving a key revoked any other way (an older `rlqr`, SQL by hand).
        tenant = tenant_for_key_id(session, signed_in.api_key_id)
        if tenant is None:
            session.delete(signed_in)
            session.commit()
        return tenant

    async def sign_in(self, key: str) -> str | None:
        """A new session for the API key `key`: its token, for the cookie (None if the key is not
        valid)."""
        return await run_in_threadpool(self._start_session, key)

    async def sign_out(self) -> None:
        """The session, if there is one, ended: its token no longer signs anyone in."""
        if self.session_token:
            await run_in_threadpool(self._end_session, self.session_token)

    def check_csrf(self, posted: str) -> None:
        """403 unless the form's token is the one its page carried: the session's
        (`session_csrf_token`), or before signing in the browser's CSRF cookie."""
        expected = session_csrf_token(self.session_token) if self.session_token else self.csrf_token
        if not expected or not posted or not secrets.compare_digest(expected, posted):
            raise Problem(
                403, "Forbidden", "the form's CSRF token is missing or stale: reload the page", "csrf"
            )

    def _for_tenant(self, work: Work[Result], writes: bool, signed_out: Callable[[], Result]) -> Result:
        with self.database.write_session() if writes else self.database.session() as session:
            tenant = self.tenant(session)
            if tenant is None:
                return signed_out()
            self.request_rate.check(tenant)  # the API's limit: pages, images and streams count alike
            return work(session, tenant)

    def _start_session(self, key: str) -> str | None:
        with self.database.write_session() as session:
            signing_key = active_key(session, key)
            if signing_key is None:
                return None
            token = secrets.token_urlsafe(32)
            session.add(
                DashboardSession(
                    digest=digest(token),
                    tenant_id=signing_key.tenant_id,
                    api_key_id=signing_key.id,
                    expires_at=now() + SESSION_LIFETIME,
                )
            )
            session.commit()
            return token

    def _end_session(self, token: str) -> None:
        with self.database.write_session() as session:
            session.execute(delete(DashboardSession).where(DashboardSession.digest == digest(token)))
            session.commit()


def _unauthorized() -> NoReturn:
    raise Problem(401, "Unauthorized", "sign in first")


async def current_visitor(
    request: Request,
    session_token: Annotated[str | None, Cookie(alias=SESSION_COOKIE)] = None,
    csrf_token: Annotated[str | None, Cookie(alias=CSRF_COOKIE)] = None,
) -> Visitor:
    return Visitor(session_token, csrf_token, request.app.state.database, request.app.state.request_rate)


VisitorDep = Annotated[Visitor, Depends(current_visitor)]


async def form_action(
    visitor: Visitor,
    csrf: str,
    action: Work[object],
    done: str,
    refused: Callable[[ServiceError], Work[Response]],
) -> Response:
    """A signed-in tenant's form: its CSRF token checked (403), `action(session, tenant)` run in
    a write transaction (401 if signed out), then a 303 to `done`. An action the service refuses
    (a `ServiceError`, its writes rolled back) answers with the page `refused(error)` renders,
    in a new session: the refusal in words, where the form was."""
    visitor.check_csrf(csrf)
    try:
        await visitor.run(action, writes=True)
    except ServiceError as error:
        return await visitor.run(refused(error))
    return redirect(done)
