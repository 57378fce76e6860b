"""The service's errors as HTTP answers, in one place: the one sentence a request's validation
errors become (:func:`validation_sentence`) and the JSON handlers (:func:`add_json_handlers`) that
the API and each mounted sub-application install (a sub-application then overrides those whose
answer is a page).

Every error answer of the JSON API is ``{"detail": "<one sentence>"}``.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.core.auth import CsrfError
from server.core.errors import ServiceError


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
    return error_json(exc.status_code, exc.detail)


async def invalid_request(request: Request, exc: RequestValidationError) -> Response:
    return error_json(422, validation_sentence(exc.errors()))


async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return error_json(exc.status_code, detail, getattr(exc, "headers", None))


async def csrf_refused(request: Request, exc: CsrfError) -> Response:
    return error_json(403, str(exc))


def add_json_handlers(app: FastAPI) -> None:
    """The JSON answers of the service's errors, validation errors, HTTP errors and CSRF refusals."""
    app.add_exception_handler(ServiceError, service_error)
    app.add_exception_handler(RequestValidationError, invalid_request)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(CsrfError, csrf_refused)
