"""What every request passes before any route sees it: one text rule, the token, a body cap.

``install(app)`` adds :class:`RequestGuard`, a plain ASGI middleware (an exhausted database
pool's 503 is ``server.core.errors.outage``'s). For each HTTP request, in this order:

1. **Text.** The path, every query name and value, and every header value must be text without
   NUL (and the path and query UTF-8), or the answer is a 422 with one sentence. Python holds a
   NUL or a lone surrogate as a ``str``, but PostgreSQL refuses to store either (a 500) and
   SQLite stores it silently, so the rule applies before anything can reach a row.
2. **The token before the body.** A request with a body, to a route whose own dependencies
   (``dependencies=[...]``: the bearer token) need nothing from the body, has them run first;
   a refusal (401) is answered without reading a byte of the body, so an unauthenticated
   client cannot make the server buffer or parse anything.
   The auth dependency a route takes as a parameter (``server.core.deps.RequireAccess``,
   marked ``runs_before_body``) is run so too; a CSRF token carried in a form is checked by the
   route's own run of it, once the body was read under the cap.
3. **The body, counted while read.** Every body, whatever its type (JSON, a form, multipart), is
   read under its route's cap (``Content-Length`` first, then chunk by chunk), so no more than
   the cap is ever held: ``LASST_MAX_BODY_MB``, or the route's own :class:`BodyRule`
   (:func:`body_rule`: a smaller cap, the only content types it takes). Then every string of a
   JSON or URL-encoded body (keys and values of JSON, names and values of a form) goes through
   the same text rule as the URL. Only a route marked :func:`streams_body` (a scene upload)
   reads its body itself: it streams it to disk under its own cap (``LASST_MAX_UPLOAD_MB``) and
   applies the rule to its fields.

Length caps stay with each field (``server.core.text``); this rule is about what may be stored
at all.
"""
from __future__ import annotations

import json
import sys
from contextlib import AsyncExitStack
from dataclasses import dataclass
from typing import Any, Awaitable, Callable, TypeVar
from urllib.parse import parse_qsl, unquote_to_bytes

from fastapi import FastAPI, HTTPException
from starlette.requests import Request

from server.core.auth import CsrfError
from server.core.http import error_json
from server.core.settings import get_settings
from server.core.text import text_problem

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]

#: The JSON nesting a request may have.
MAX_JSON_DEPTH = 64
_NO_CAP = sys.maxsize
_BODY_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: Set in the scope of the request the guard's own run of a dependency sees: the body is not
#: readable yet (``RequireAccess`` leaves a form's CSRF field to the route's run).
BEFORE_BODY = "lasst.before_body"
#: The digits Python reads in one integer (``sys.get_int_max_str_digits``'s default).
MAX_INT_DIGITS = 4300
#: The attribute :func:`body_rule` and :func:`streams_body` set on an endpoint.
_RULE_ATTRIBUTE = "__lasst_body_rule__"

Endpoint = TypeVar("Endpoint", bound=Callable[..., Any])


@dataclass(frozen=True)
class BodyRule:
    """What a route's body may be: at most ``cap`` bytes (None: ``LASST_MAX_BODY_MB``), of one
    of ``content_types`` (None: any), or ``streamed`` by the route itself under its own cap."""

    cap: int | None = None
    content_types: frozenset[str] | None = None
    streamed: bool = False


def body_rule(cap: int | None = None, content_types: tuple[str, ...] | None = None
              ) -> Callable[[Endpoint], Endpoint]:
    """Decorator of an endpoint whose body has a smaller cap or only some content types."""
    rule = BodyRule(cap, frozenset(content_types) if content_types else None)

    def mark(endpoint: Endpoint) -> Endpoint:
        setattr(endpoint, _RULE_ATTRIBUTE, rule)
        return endpoint

    return mark


def streams_body(endpoint: Endpoint) -> Endpoint:
    """Decorator of an endpoint that streams its (multipart) body to disk under its own cap."""
    setattr(endpoint, _RULE_ATTRIBUTE, BodyRule(streamed=True))
    return endpoint


def cap_router_bodies(routes, cap: int) -> None:
    """Give every endpoint of ``routes`` without a rule of its own the body cap ``cap``."""
    for route in routes:
        endpoint = getattr(route, "endpoint", None)
        if endpoint is not None and not hasattr(endpoint, _RULE_ATTRIBUTE):
            setattr(endpoint, _RULE_ATTRIBUTE, BodyRule(cap))


def _size(n: int) -> str:
    return f"{n / 2**20:g} MB" if n >= 2**20 else f"{n / 1024:g} KB"


def _header(scope: Scope, name: bytes) -> bytes | None:
    for key, value in scope.get("headers", ()):
        if key.lower() == name:
            return value
    return None


def _text(value: str, what: str) -> str | None:
    return text_problem(value, what, _NO_CAP)


def url_problem(scope: Scope) -> str | None:
    """Why the request line or a header is not acceptable text (one sentence), or None."""
    raw_path = scope.get("raw_path") or scope.get("path", "").encode("utf-8", "surrogatepass")
    try:
        path = unquote_to_bytes(raw_path).decode("utf-8")
    except UnicodeDecodeError:
        return "the request path is not UTF-8 text"
    problem = _text(path, "the request path")
    if problem is not None:
        return problem
    query = scope.get("query_string", b"")
    if query:
        problem = _pairs_problem(query, "the query string", "a query parameter name", "query")
        if problem is not None:
            return problem
    for name, value in scope.get("headers", ()):
        if b"\x00" in value:
            return f"the header {name.decode('latin-1')[:40]!r} contains a NUL character"
    return None


def _pairs_problem(raw: bytes, whole: str, name_what: str, value_what: str) -> str | None:
    """The first name or value of URL-encoded pairs (a query string, a form body) that breaks the
    text rule; ``whole`` names them all when they are not UTF-8."""
    try:
        pairs = parse_qsl(raw.decode("latin-1"), keep_blank_values=True, encoding="utf-8",
                          errors="strict")
    except UnicodeDecodeError:
        return f"{whole} is not UTF-8 text"
    for name, value in pairs:
        problem = _text(name, name_what) or _text(value, f"{value_what} {name[:40]!r}")
        if problem is not None:
            return problem
    return None


def json_problem(value: Any) -> str | None:
    """The first string of a parsed JSON value (keys included) that breaks the text rule."""
    stack: list[tuple[Any, str, int]] = [(value, "the body", 0)]
    while stack:
        item, where, depth = stack.pop()
        if depth > MAX_JSON_DEPTH:
            return f"the request body is nested more than {MAX_JSON_DEPTH} levels deep"
        if isinstance(item, str):
            problem = _text(item, where)
            if problem is not None:
                return problem
        elif isinstance(item, dict):
            for key, child in item.items():
                problem = _text(key, f"a key of {where}")
                if problem is not None:
                    return problem
                stack.append((child, key if where == "the body" else f"{where}.{key}", depth + 1))
        elif isinstance(item, list):
            stack.extend((child, f"{where}[{i}]", depth + 1) for i, child in enumerate(item))
    return None


def body_problem(content_type: str, body: bytes) -> str | None:
    """Why a JSON or form body breaks the text rule, or None (a body that does not parse is
    left to the route, whose answer names where it breaks)."""
    if content_type == "application/x-www-form-urlencoded":
        return _pairs_problem(body, "the form", "a form field name", "form field")
    try:
        parsed = json.loads(body)
    except RecursionError:
        return f"the request body is nested more than {MAX_JSON_DEPTH} levels deep"
    except json.JSONDecodeError:
        return None
    except ValueError:  # valid JSON that Python will not read: an integer too long
        return (f"the request body holds an integer of more than {MAX_INT_DIGITS} digits, "
                "longer than any value takes")
    return json_problem(parsed)


def _is_checked_body(content_type: str) -> bool:
    """JSON (what FastAPI parses, also when no type is given) and urlencoded forms."""
    return (not content_type or content_type == "application/json"
            or content_type.endswith("+json")
            or content_type == "application/x-www-form-urlencoded")


class RequestGuard:
    """The ASGI middleware of the module docstring.

    The body is guarded inside ``receive``: the first time the application asks for the body
    (after routing, before FastAPI parses it or solves any dependency) the matched endpoint's
    own dependencies are run, then the body is read under the cap and checked. A refusal is an
    ``HTTPException``, which FastAPI passes on from body reading to the app's handler.
    """

    def __init__(self, app, application: FastAPI) -> None:
        self.app = app
        self.application = application
        self._guards: dict[Any, tuple[str, list]] | None = None
        self._dependants: dict[tuple[int, int], Any] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        problem = url_problem(scope)
        if problem is not None:
            await _refuse(scope, receive, send, 422, problem)
            return
        length = _header(scope, b"content-length")
        chunked = b"chunked" in (_header(scope, b"transfer-encoding") or b"").lower()
        try:
            declared = int(length) if length is not None else None
        except ValueError:
            await _refuse(scope, receive, send, 400, "Content-Length is not a number")
            return
        if scope["method"] not in _BODY_METHODS or not (chunked or (declared or 0) > 0):
            await self.app(scope, receive, send)
            return
        await self.app(scope, self._guarded_receive(scope, receive, declared), send)

    def _guarded_receive(self, scope: Scope, receive: Receive, declared: int | None) -> Receive:
        state = {"first": True}

        async def guarded() -> dict[str, Any]:
            if not state["first"]:
                return await receive()
            state["first"] = False
            await self._run_dependencies(scope)
            rule = getattr(scope.get("endpoint"), _RULE_ATTRIBUTE, None) or BodyRule()
            if rule.streamed:
                return await receive()
            content_type = (_header(scope, b"content-type") or b"").decode("latin-1")
            content_type = content_type.split(";", 1)[0].strip().lower()
            if rule.content_types is not None and content_type not in rule.content_types:
                raise HTTPException(415, f"this route takes a body of type "
                                         f"{' or '.join(sorted(rule.content_types))} only",
                                    headers={"Connection": "close"})
            if rule.cap is None:
                cap, setting = get_settings().max_body_bytes, " (LASST_MAX_BODY_MB)"
            else:
                cap, setting = rule.cap, " of this route"
            body = await _read_capped(receive, declared, cap, setting)
            if body is None:
                return {"type": "http.disconnect"}
            if not _is_checked_body(content_type):
                return {"type": "http.request", "body": body, "more_body": False}
            problem = body_problem(content_type, body)
            if problem is not None:
                raise HTTPException(status_code=422, detail=problem)
            return {"type": "http.request", "body": body, "more_body": False}

        return guarded

    def _guard_map(self) -> dict[Any, tuple[str, list]]:
        """endpoint -> (its path, the dependencies it declares with its router's)."""
        if self._guards is None:
            guards: dict[Any, tuple[str, list]] = {}
            _collect(self.application.router.routes, [], guards)
            self._guards = guards
        return self._guards

    async def _run_dependencies(self, scope: Scope) -> None:
        """The matched endpoint's own dependencies (the token), from the headers alone; an
        ``HTTPException`` (401) when one refuses."""
        found = self._guard_map().get(scope.get("endpoint"))
        if not found:
            return
        path, dependencies = found
        from fastapi.dependencies.models import Dependant
        from fastapi.dependencies.utils import get_dependant, solve_dependencies

        request = Request({**scope, BEFORE_BODY: True})
        async with AsyncExitStack() as stack:
            for i, dep in enumerate(dependencies):
                key = (id(scope.get("endpoint")), i)
                dependant = self._dependants.get(key)
                if dependant is None:
                    # solve_dependencies calls what a dependant depends on, not the dependant
                    # itself: the dependency goes under an empty parent.
                    inner = dep if isinstance(dep, Dependant) else get_dependant(
                        path=path, call=dep.dependency)
                    dependant = self._dependants[key] = Dependant(path=path, dependencies=[inner])
                if dependant.body_params:
                    continue
                try:
                    await solve_dependencies(request=request, dependant=dependant,
                                             async_exit_stack=stack, embed_body_fields=False)
                except HTTPException as exc:
                    # The body stays unread: the connection is closed after the answer.
                    raise HTTPException(exc.status_code, exc.detail,
                                        headers={**(exc.headers or {}), "Connection": "close"})
                except CsrfError as exc:
                    # Raised while FastAPI reads the body, only an HTTPException keeps its status.
                    raise HTTPException(403, str(exc), headers={"Connection": "close"})


def _collect(routes, inherited: list, out: dict) -> None:
    """Every endpoint under ``routes`` with the dependencies its route and routers declare
    (FastAPI keeps an included router's dependencies on the include, or merged on the route)."""
    for route in routes:
        original = getattr(route, "original_router", None)
        context = getattr(route, "include_context", None)
        if original is not None and context is not None:
            _collect(original.routes, inherited + list(getattr(context, "dependencies", None)
                                                        or ()), out)
            continue
        endpoint = getattr(route, "endpoint", None)
        if endpoint is not None and hasattr(route, "dependencies"):
            # The parameters' dependencies that need only the headers (the auth dependency).
            params = [d for d in getattr(getattr(route, "dependant", None), "dependencies", ())
                      if getattr(d.call, "runs_before_body", False)]
            out[endpoint] = (getattr(route, "path_format", "") or "",
                             inherited + list(route.dependencies or ()) + params)
        elif getattr(route, "routes", None):
            _collect(route.routes, inherited, out)


async def _read_capped(receive: Receive, declared: int | None, cap: int,
                      setting: str = " (LASST_MAX_BODY_MB)") -> bytes | None:
    """The whole body, refused (413) as soon as it is declared or counted beyond ``cap``; None
    when the client went away."""
    too_large = f"the request body is larger than the limit of {_size(cap)}{setting}"
    if declared is not None and declared > cap:
        raise HTTPException(413, too_large, headers={"Connection": "close"})
    body = bytearray()
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return None
        body += message.get("body", b"")
        if len(body) > cap:
            raise HTTPException(413, too_large, headers={"Connection": "close"})
        if not message.get("more_body", False):
            return bytes(body)


async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, detail: str) -> None:
    # The connection is closed after a refusal with an unread body: the rest is never read.
    headers = {"Connection": "close"} if status in (400, 413) else None
    response = error_json(status, detail, headers)
    await response(scope, receive, send)


def install(app: FastAPI) -> None:
    """Add the guard to ``app``."""
    app.add_middleware(RequestGuard, application=app)
