"""FastAPI dependencies shared by the domains: ``SettingsDep``, ``SessionDep`` and the one way in,
``require_access``.

``dependencies=[Depends(require_access)]`` on a router guards its endpoints: a request passes with
``Authorization: Bearer <token>`` (the API token) or with the web app's session cookie; a
state-changing request (POST, PATCH, PUT, DELETE) by cookie must also carry the session's CSRF
token, as the header ``X-CSRF-Token`` or, in a URL-encoded form, the field ``csrf_token``. No
credentials, or a wrong token, answer 401; a cookie request without its CSRF token 403. A
cookie whose session was signed out (``server.core.throttle.revoke``) is no credential.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from server.core import auth, throttle
from server.core.db import get_session, get_sessionmaker
from server.core.request_guards import BEFORE_BODY
from server.core.settings import Settings, get_settings

_bearer = HTTPBearer(auto_error=False, description="the API token printed by `lasst serve`")

SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
UNAUTHORISED = "missing or wrong API token: send 'Authorization: Bearer <token>'"


@dataclass(frozen=True)
class Access:
    """Who is calling: by ``"token"`` (bearer) or by ``"session"`` (the web app's cookie).

    ``csrf`` is the session's CSRF token (what its pages put in their forms; empty for a bearer
    call). ``csrf_pending``: a multipart body whose token is one of its fields, checked by the
    route with :meth:`check_csrf` once the fields are parsed (only where the dependency was made
    with ``csrf_in_multipart=True``).
    """

    by: str
    sign_in: auth.SignIn | None = None
    csrf: str = ""
    csrf_pending: bool = False

    def check_csrf(self, given: str | None) -> None:
        """CsrfError unless a cookie caller's ``given`` token is the session's."""
        if self.sign_in is not None:
            auth.check_csrf(self.csrf, given)


def live_sign_in(request: Request, api_token: str) -> auth.SignIn | None:
    """The web-app session the request's cookie proves and nobody signed out, or None."""
    sess = auth.read_sign_in(request.cookies.get(auth.SIGN_IN_COOKIE), api_token)
    if sess is None:
        return None
    with get_sessionmaker()() as db:
        return None if throttle.is_revoked(db, sess.session_id) else sess


def _content_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


class RequireAccess:
    """The one auth dependency (see the module's docstring); ``require_access`` is the instance
    every router uses. ``RequireAccess(csrf_in_multipart=True)`` is for a route that streams a
    multipart body itself and checks its ``csrf_token`` field (``Access.check_csrf``)."""

    #: The request guard runs it before any byte of the body is read (a 401 reads none).
    runs_before_body = True

    def __init__(self, csrf_in_multipart: bool = False) -> None:
        self.csrf_in_multipart = csrf_in_multipart

    async def __call__(
        self,
        request: Request,
        settings: SettingsDep,
        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> Access:
        expected = settings.resolve_api_token(create=True)
        if request.headers.get("authorization") is not None:
            if (credentials is not None and credentials.scheme.lower() == "bearer"
                    and auth.token_matches(credentials.credentials, expected)):
                return Access(by="token")
            raise _unauthorised()
        # A database read (sign-outs are recorded there), off the event loop.
        sess = await run_in_threadpool(live_sign_in, request, expected)
        if sess is None:
            raise _unauthorised()
        access = Access(by="session", sign_in=sess, csrf=auth.csrf_token(expected, sess))
        if request.method in SAFE_METHODS:
            return access
        given = request.headers.get(auth.CSRF_HEADER)
        if given is None:
            kind = _content_type(request)
            if request.scope.get(BEFORE_BODY) and kind == "application/x-www-form-urlencoded":
                # The guard's run, before the body: the route's run checks the form's field.
                return access
            if kind == "application/x-www-form-urlencoded":
                value = (await request.form()).get(auth.CSRF_FIELD)
                given = value if isinstance(value, str) else None
            elif kind == "multipart/form-data" and self.csrf_in_multipart:
                return Access(by="session", sign_in=sess, csrf=access.csrf, csrf_pending=True)
        access.check_csrf(given)
        return access


def _unauthorised() -> HTTPException:
    return HTTPException(status_code=status.HTTP_401_UNAUTHORIZED, detail=UNAUTHORISED,
                         headers={"WWW-Authenticate": "Bearer"})


require_access = RequireAccess()
AccessDep = Annotated[Access, Depends(require_access)]
