"""Signing in and out of the web app: the API token typed once becomes the session cookie
(``server.core.auth``) that the service's one dependency accepts beside the bearer token."""
from __future__ import annotations

import datetime as dt
import logging

from fastapi import APIRouter, Depends, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from server.core import auth, throttle
from server.core.deps import AccessDep, SessionDep, SettingsDep, live_sign_in
from server.core.request_guards import body_rule
from server.webapp.pages import field, page, see_other

log = logging.getLogger("lasst.webapp")

router = APIRouter()


def _secure(request: Request) -> bool:
    return request.url.scheme == "https"


@router.get("/")
def home() -> RedirectResponse:
    return see_other("/app/scenes")


def _login_page(request: Request, settings, next_path: str, error: str | None = None,
                status_code: int = 200) -> HTMLResponse:
    nonce = auth.new_nonce()
    token = settings.resolve_api_token(create=True)
    resp = page(request, "login.html", None, status_code=status_code, title="Sign in",
                login_csrf=auth.login_csrf_token(token, nonce), next_path=next_path, error=error)
    resp.set_cookie(auth.LOGIN_COOKIE, nonce, max_age=auth.LOGIN_MAX_AGE_S, path=auth.LOGIN_PATH,
                    httponly=True, samesite="strict", secure=_secure(request))
    return resp


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, settings: SettingsDep, next: str | None = None) -> Response:
    token = settings.resolve_api_token(create=True)
    if live_sign_in(request, token) is not None:
        return see_other(auth.safe_next(next))
    return _login_page(request, settings, auth.safe_next(next))


def sign_in_limit(settings) -> throttle.Limit:
    return throttle.Limit(throttle.SIGN_IN, settings.signin_failures, settings.throttle_window_s)


#: A sign-in form is the token, its CSRF field and where to go next: a few hundred bytes.
SIGN_IN_BODY_LIMIT = 8 * 1024


def login_form_cookie(request: Request) -> None:
    """A sign-in comes from the sign-in page, which set its CSRF cookie: without it the form is
    refused (403) before a byte of it is read."""
    if not request.cookies.get(auth.LOGIN_COOKIE):
        raise auth.CsrfError("the sign-in form's security token is missing or out of date; "
                             "reload the sign-in page and try again")


@router.post("/login", dependencies=[Depends(login_form_cookie)])
@body_rule(cap=SIGN_IN_BODY_LIMIT, content_types=("application/x-www-form-urlencoded",))
async def login(request: Request, settings: SettingsDep, db: SessionDep) -> Response:
    form = await request.form()
    nonce = request.cookies.get(auth.LOGIN_COOKIE) or ""
    token = settings.resolve_api_token(create=True)
    next_path = auth.safe_next(str(form.get("next") or ""))
    auth.check_csrf(auth.login_csrf_token(token, nonce) if nonce else "",
                    field(form, auth.CSRF_FIELD))
    rule, client = sign_in_limit(settings), request.client.host if request.client else None
    # Checked before the token: while a client is throttled even the right token is refused,
    # so guessing learns nothing from the answers.
    wait = await run_in_threadpool(throttle.retry_after, db, rule, client)
    if wait is not None:
        log.warning("web app: sign-in throttled for %s (%d s left)", client, wait)
        resp = _login_page(request, settings, next_path, status_code=429,
                           error=f"Too many wrong sign-ins from this address; try again in "
                                 f"{wait} seconds.")
        resp.headers["Retry-After"] = str(wait)
        return resp
    if not auth.token_matches(field(form, "token"), token):
        await run_in_threadpool(throttle.record_failure, db, rule, client)
        log.info("web app: a sign-in with a wrong token was refused")
        return _login_page(request, settings, next_path, status_code=401,
                           error="That is not this server's API token. Copy it from what lasst "
                                 "serve printed at start, or from the LASST_API_TOKEN "
                                 "environment variable.")
    await run_in_threadpool(throttle.record_success, db, rule, client)
    _sess, cookie = auth.issue_sign_in(token)
    resp = see_other(next_path)
    resp.set_cookie(auth.SIGN_IN_COOKIE, cookie, max_age=auth.SIGN_IN_MAX_AGE_S,
                    path=auth.COOKIE_PATH, httponly=True, samesite="strict", secure=_secure(request))
    resp.delete_cookie(auth.LOGIN_COOKIE, path=auth.LOGIN_PATH)
    return resp


@router.post("/logout")
def logout(access: AccessDep, db: SessionDep) -> Response:
    if access.sign_in is not None:  # the cookie is refused from now on, wherever it was copied
        throttle.revoke(db, access.sign_in.session_id, dt.datetime.fromtimestamp(
            access.sign_in.issued_at + auth.SIGN_IN_MAX_AGE_S, dt.timezone.utc))
    resp = see_other("/app/login")
    resp.delete_cookie(auth.SIGN_IN_COOKIE, path=auth.COOKIE_PATH, httponly=True,
                       samesite="strict")
    return resp
