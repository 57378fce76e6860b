"""Who may call the service: the API token (bearer) or the web app's session cookie, with
CSRF tokens, using only the standard library (``hmac``).

* :func:`token_matches` is the one comparison of a given token with the service's (constant
  time); the bearer check, the web app's sign-in and the study's preview all call it.
* The API token is typed once on ``/app/login``; the server answers with a cookie holding a
  random session id, an issue time and an HMAC-SHA256 over both. The key is derived from the API
  token, so the cookie never carries the token and changing the token signs everybody out.
* The cookie is ``HttpOnly``, ``SameSite=Strict``, sent to the whole service (path ``/``, so that
  the JSON API's downloads which the pages link to are authorised by it; ``Secure`` over HTTPS)
  and expires after ``SIGN_IN_MAX_AGE_S``.
* CSRF: every form of a signed-in page carries ``HMAC(key, "csrf:" + session id)`` (hidden
  field ``csrf_token`` or header ``X-CSRF-Token`` for scripts); the sign-in form, which has no
  session yet, is bound the same way to a random nonce cookie set with the form.
"""
from __future__ import annotations

import base64
import hashlib
import hmac
import json
import secrets
import time
from dataclasses import dataclass

SIGN_IN_COOKIE = "lasst_app_session"
LOGIN_COOKIE = "lasst_app_login"
COOKIE_PATH = "/"
LOGIN_PATH = "/app/login"
SIGN_IN_MAX_AGE_S = 12 * 3600
LOGIN_MAX_AGE_S = 3600
CSRF_FIELD = "csrf_token"
CSRF_HEADER = "x-csrf-token"


class CsrfError(Exception):
    """A state-changing request without the right CSRF token (answered with 403)."""


def _key(api_token: str) -> bytes:
    return hmac.new(api_token.encode(), b"lasst web app session key v1", hashlib.sha256).digest()


def _mac(key: bytes, message: str) -> str:
    digest = hmac.new(key, message.encode(), hashlib.sha256).digest()
    return base64.urlsafe_b64encode(digest).decode().rstrip("=")


@dataclass(frozen=True)
class SignIn:
    """A researcher's sign-in to the web app (what its cookie proves); not a database session
    nor a participant's visit."""
    session_id: str
    issued_at: int


def token_matches(given: str | None, api_token: str) -> bool:
    """Whether ``given`` (surrounding blanks ignored) is the service's token, in constant time."""
    if not given or not api_token:
        return False
    return hmac.compare_digest(given.strip().encode(), api_token.encode())


def issue_sign_in(api_token: str, now: float | None = None) -> tuple[SignIn, str]:
    """A new session and its cookie value."""
    sess = SignIn(session_id=secrets.token_urlsafe(18), issued_at=int(now or time.time()))
    payload = base64.urlsafe_b64encode(
        json.dumps({"sid": sess.session_id, "iat": sess.issued_at}, separators=(",", ":")).encode()
    ).decode().rstrip("=")
    return sess, f"{payload}.{_mac(_key(api_token), 'session:' + payload)}"


def read_sign_in(cookie: str | None, api_token: str, now: float | None = None) -> SignIn | None:
    """The session a cookie proves, or None (missing, forged, signed with an old token, expired)."""
    if not cookie or cookie.count(".") != 1:
        return None
    payload, mac = cookie.split(".")
    if not hmac.compare_digest(mac, _mac(_key(api_token), "session:" + payload)):
        return None
    try:
        data = json.loads(base64.urlsafe_b64decode(payload + "=" * (-len(payload) % 4)))
        sess = SignIn(session_id=str(data["sid"]), issued_at=int(data["iat"]))
    except (ValueError, KeyError, TypeError):
        return None
    age = (now or time.time()) - sess.issued_at
    if age < -60 or age > SIGN_IN_MAX_AGE_S:
        return None
    return sess


def csrf_token(api_token: str, session: SignIn) -> str:
    return _mac(_key(api_token), "csrf:" + session.session_id)


def login_csrf_token(api_token: str, nonce: str) -> str:
    return _mac(_key(api_token), "login:" + nonce)


def check_csrf(expected: str, given: str | None) -> None:
    if not given or not hmac.compare_digest(expected.encode(), given.encode()):
        raise CsrfError("the form's security token is missing or out of date; reload the page "
                        "and try again")


def new_nonce() -> str:
    return secrets.token_urlsafe(18)


def safe_next(path: str | None) -> str:
    """Where to go after signing in: a path inside the app, never another site."""
    if path and path.startswith("/app/") and not path.startswith("//") and "\\" not in path \
            and not path.startswith("/app/login"):
        return path
    return "/app/scenes"
