"""The service's errors as HTTP answers, in one place: the one sentence a request's validation
errors become (:func:`validation_sentence`) and the JSON handlers (:func:`add_json_handlers`) that
the API and each mounted sub-application install (a sub-application then overrides those whose
answer is a page).

Every error answer of the JSON API is ``{"detail": "<one sentence>"}``, an unexpected exception's
too (:func:`unexpected`: an outage is a 503 with ``Retry-After`` or a 507, anything else a 500;
never a text page or a dropped connection).
"""
from __future__ import annotations

import logging

from collections.abc import Iterable, Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.core.auth import CsrfError
from server.core.errors import ServiceError, outage, outage_types

log = logging.getLogger("lasst.server")


def validation_sentence(errors: Iterable[Mapping[str, Any]]) -> str:
    """pydantic's or FastAPI's validation errors as one sentence: ``where: what; where: what``
    (a body that is not JSON at all: that, with the character it stopped at)."""
    parts = []
    for err in errors:
        if err.get("type") == "json_invalid":
            at = next((x for x in err.get("loc", ()) if isinstance(x, int)), None)
            where = f" (at character {at})" if at is not None else ""
            return (f"the request body is not valid JSON{where}: "
                    f"{err.get('ctx', {}).get('error', 'decode error')}")
        loc = ".".join(str(x) for x in err.get("loc", ()) if x not in ("body",))
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts) or "invalid request"


def error_json(status_code: int, detail: str, headers: Mapping[str, str] | None = None
               ) -> JSONResponse:
    return JSONResponse(status_code=status_code, content={"detail": detail},
                        headers=dict(headers) if headers else None)


async def service_error(request: Request, exc: ServiceError) -> Response:
    return error_json(exc.status_code, exc.detail, exc.headers)


async def unexpected(request: Request, exc: Exception) -> Response:
    """What no other handler answers: an outage's 503/507 (``errors.outage``), else a 500."""
    known = outage(exc)
    if known is not None:
        log.warning("%s %s: %s (%s: %s)", request.method, request.url.path, known.detail,
                    type(exc).__name__, str(exc)[:300])
        return error_json(known.status_code, known.detail, known.headers)
    log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
    return error_json(500, "the server failed to answer this request (an internal error, "
                           "logged); retry, or report it if it persists")


async def invalid_request(request: Request, exc: RequestValidationError) -> Response:
    return error_json(422, validation_sentence(exc.errors()))


#: The methods a 405's ``Allow`` may name (HEAD goes with GET without being declared).
_METHODS = ("GET", "POST", "PUT", "PATCH", "DELETE")


def allowed_methods(request: Request) -> list[str]:
    """The methods the answering application documents for this path (Starlette's own 405 names
    only the first matching route's): from its OpenAPI document, a literal path before the
    parametrised ones it also fits (``/studies/methods``, not ``/studies/{study_id}``); else from
    its routes."""
    import re

    from starlette.routing import Match, Mount

    root, path = request.scope.get("root_path", ""), request.scope["path"]
    if root and path.startswith(root):
        path = path[len(root):]
    documented = request.app.openapi().get("paths", {}) if request.app.openapi_url else {}
    fits = [(template, item) for template, item in documented.items()
            if re.fullmatch(re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template)), path)]
    literal = [(t, item) for t, item in fits if "{" not in t]
    for _, item in literal or fits[:1]:
        return [m for m in _METHODS if m.lower() in item]
    routes = [r for r in request.app.routes if not isinstance(r, Mount)]
    return [m for m in _METHODS
            if any(r.matches({**request.scope, "method": m})[0] == Match.FULL for r in routes)]


async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    headers = dict(getattr(exc, "headers", None) or {})
    if exc.status_code == 405:
        headers["Allow"] = ", ".join(allowed_methods(request))
    return error_json(exc.status_code, detail, headers)


async def csrf_refused(request: Request, exc: CsrfError) -> Response:
    return error_json(403, str(exc))


def add_json_handlers(app: FastAPI) -> None:
    """The JSON answers of the service's errors, validation errors, HTTP errors, CSRF refusals
    and every unexpected exception."""
    app.add_exception_handler(ServiceError, service_error)
    app.add_exception_handler(RequestValidationError, invalid_request)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(CsrfError, csrf_refused)
    # The classes of outages by name (answered where raised), and the rest: Starlette answers
    # an ``Exception`` handler's response, then closes the connection.
    for kind in outage_types():
        app.add_exception_handler(kind, unexpected)
    app.add_exception_handler(Exception, unexpected)
