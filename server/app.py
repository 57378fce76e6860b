"""The composition root: ``server.app:app``, the one place the FastAPI application is built.

It includes each room's router (health, scenes, jobs, the study toolbox) and mounts the
researchers' web app (``/app``, pages over those rooms' services), maps the service's error
family to HTTP in one handler, and runs the startup recovery of queued jobs. A new room is one
more ``include_router`` line here.

Every endpoint needs ``Authorization: Bearer <token>`` except ``/healthz``, ``/docs``, ``/redoc``,
``/openapi.json``, the participant pages of a study and the web app (its own session cookie,
signed in once with the same token). Errors are JSON
``{"detail": "<one sentence>"}`` (HTML on a participant's page).
"""
from __future__ import annotations

import logging
import threading
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.core import lifecycle
from server.core.apidocs import mount_api_docs
from server.core.db import session_scope
from server.core.deps import require_token
from server.core.errors import ServiceError
from server.core.schemas import ErrorResponse
from server.core.settings import get_settings
from server.experiments.routes import router as experiments_router
from server.health.routes import router as health_router
from server.jobs.routes import router as jobs_router
from server.scenes.routes import router as scenes_router
from server.webapp import mount as mount_webapp
from study_app import routes as study_routes

log = logging.getLogger("lasst.server")

#: The error answers a token-guarded endpoint may give, for the OpenAPI document.
ERRORS = {code: {"model": ErrorResponse} for code in (400, 401, 404, 409, 413, 422, 503)}


def _recover_in_background() -> None:
    def run() -> None:
        try:
            settings = get_settings()
            with session_scope() as session:
                sent = lifecycle.recover(session, settings, resend="queued")
            if sent:
                log.info("re-sent %d queued job(s) to the workers", len(sent))
        except Exception as exc:  # noqa: BLE001
            log.warning("startup recovery of queued jobs failed: %s", exc)

    threading.Thread(target=run, name="lasst-recover", daemon=True).start()


@asynccontextmanager
async def lifespan(app: FastAPI):
    settings = get_settings()
    settings.storage.ensure_dirs()
    settings.storage.remove_stale_staging()
    settings.resolve_api_token(create=True)
    if settings.recover_on_startup:
        _recover_in_background()
    yield


async def _service_error(request: Request, exc: ServiceError) -> Response:
    page = study_routes.error_page(request, exc)
    if page is not None:
        return page
    return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail})


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    parts = []
    for err in exc.errors():
        if err.get("type") == "json_invalid":
            at = next((x for x in err.get("loc", ()) if isinstance(x, int)), None)
            where = f" (at character {at})" if at is not None else ""
            return JSONResponse(status_code=422, content={
                "detail": f"the request body is not valid JSON{where}: "
                          f"{err.get('ctx', {}).get('error', 'decode error')}"})
        loc = ".".join(str(x) for x in err.get("loc", ()) if x not in ("body",))
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return JSONResponse(status_code=422, content={"detail": "; ".join(parts) or "invalid request"})


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    return JSONResponse(
        status_code=exc.status_code,
        content={"detail": exc.detail if isinstance(exc.detail, str) else str(exc.detail)},
        headers=getattr(exc, "headers", None),
    )


def create_app() -> FastAPI:
    application = FastAPI(
        title="lasst job service",
        version="0.1.0",
        description=(
            "Language-guided semantic style transfer of 3D indoor scenes, as a job service: upload "
            "a labelled room (`POST /scenes`), submit prompts per category (`POST /jobs`), poll "
            "the job and download the restyled OBJ and renders. Send `Authorization: Bearer "
            "<token>`."
        ),
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    application.add_exception_handler(ServiceError, _service_error)
    application.add_exception_handler(RequestValidationError, _validation_error)
    application.add_exception_handler(StarletteHTTPException, _http_error)

    guarded = {"dependencies": [Depends(require_token)], "responses": ERRORS}
    application.include_router(health_router)
    application.include_router(scenes_router, **guarded)
    application.include_router(jobs_router, **guarded)
    application.include_router(experiments_router, **guarded)
    study_routes.include_study(application)
    mount_webapp(application)
    mount_api_docs(application)
    return application


app = create_app()
