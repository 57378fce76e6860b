"""Signing in and out of the web app: the API token typed once becomes the session cookie
(``server.core.auth``) that the service's one dependency accepts beside the bearer token."""
from __future__ import annotations

import logging

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from server.core import auth
from server.core.deps import AccessDep, SettingsDep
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
    if auth.read_session(request.cookies.get(auth.SESSION_COOKIE), token) is not None:
        return see_other(auth.safe_next(next))
    return _login_page(request, settings, auth.safe_next(next))


@router.post("/login")
async def login(request: Request, settings: SettingsDep) -> Response:
    form = await request.form()
    nonce = request.cookies.get(auth.LOGIN_COOKIE) or ""
    token = settings.resolve_api_token(create=True)
    next_path = auth.safe_next(str(form.get("next") or ""))
    auth.check_csrf(auth.login_csrf_token(token, nonce) if nonce else "",
                    field(form, auth.CSRF_FIELD))
    if not auth.token_matches(field(form, "token"), token):
        log.info("web app: a sign-in with a wrong token was refused")
        return _login_page(request, settings, next_path, status_code=401,
                           error="That is not this server's API token. Copy it from what lasst "
                                 "serve printed at start, or from the LASST_API_TOKEN "
                                 "environment variable.")
    _sess, cookie = auth.issue_session(token)
    resp = see_other(next_path)
    resp.set_cookie(auth.SESSION_COOKIE, cookie, max_age=auth.SESSION_MAX_AGE_S,
                    path=auth.COOKIE_PATH, httponly=True, samesite="strict", secure=_secure(request))
    resp.delete_cookie(auth.LOGIN_COOKIE, path=auth.LOGIN_PATH)
    return resp


@router.post("/logout")
def logout(access: AccessDep) -> Response:
    resp = see_other("/app/login")
    resp.delete_cookie(auth.SESSION_COOKIE, path=auth.COOKIE_PATH, httponly=True,
                       samesite="strict")
    return resp
