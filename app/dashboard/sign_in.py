"""Signing in with an API key (the session's token kept in an HttpOnly cookie, the key never in
a URL) and out. Neither acts for a signed-in tenant, so neither is a `form_action`: signing in
makes the session, and signing out also clears the cookie of one that has expired."""

from typing import Annotated

from fastapi import APIRouter, Form, Request, Response

from app.dashboard.pages import SESSION_COOKIE, render, set_cookie, to_sign_in
from app.dashboard.visitor import CsrfField, VisitorDep

router = APIRouter(include_in_schema=False)


@router.post("/login")
async def login(
    request: Request, visitor: VisitorDep, key: Annotated[str, Form()], csrf: CsrfField = ""
) -> Response:
    visitor.check_csrf(csrf)
    token = await visitor.sign_in(key)
    if token is None:
        return render(
            request, "login.html", 401, title="sign in", tenant=None, error="That key is not valid."
        )
    response = to_sign_in()
    set_cookie(request, response, SESSION_COOKIE, token)
    return response


@router.post("/logout")
async def logout(visitor: VisitorDep, csrf: CsrfField = "") -> Response:
    visitor.check_csrf(csrf)
    await visitor.sign_out()
    response = to_sign_in()
    response.delete_cookie(SESSION_COOKIE)
    return response
