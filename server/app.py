"""The composition root: ``server.app:app``, the one place the FastAPI application is built.

It includes each domain's JSON router (health, scenes, jobs, experiments, the study's
``/studies``) and the deletes that cross domains (``server.deletion``), guarded by the service's one dependency (``server.core.deps.require_access``: the
API token or the web app's session cookie), installs the JSON error handlers
(``server.core.http``) and mounts two sub-applications with handlers of their own: the
researchers' web app (``/app``, with the study's pages, ``study_app.web``) and the study's
participant pages (``/study``, whose routes join this app's OpenAPI document). It runs the startup recovery of queued jobs. A new domain is one more
``include_router`` line here.

Every endpoint needs ``Authorization: Bearer <token>`` (or the web app's session) except
``/healthz``, ``/docs``, ``/redoc``, ``/openapi.json``, the participant pages of a study, a share link's ``/shared/{token}`` routes (the token is
the credential) and the web
app's sign-in. Errors are JSON ``{"detail": "<one sentence>"}`` (HTML on a page).
"""
from __future__ import annotations

import logging
import threading
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI
from fastapi.openapi.utils import get_openapi

from server.core.apidocs import finish_document, mount_api_docs
from server.core.db import session_scope
from server.core.deps import require_access
from server.core.http import add_json_handlers
from server.core.request_guards import install as install_request_guards
from server.core.schemas import API_ERRORS, error_responses
from server.core.settings import get_settings
from server.deletion.routes import router as deletion_router
from server.experiments.routes import router as experiments_router
from server.health.routes import router as health_router
from server.jobs import lifecycle
from server.jobs.routes import router as jobs_router
from server.results.routes import router as results_router
from server.scenes.reading import warm_in_background as warm_upload_reader
from server.scenes.routes import router as scenes_router
from server.shares.routes import router as shares_router, shared_router
from server.webapp.app import mount as mount_webapp
from study_app.admin import router as studies_router
from study_app.method_admin import router as method_studies_router
from study_app.app import mount as mount_study
from study_app.job_holders import register as register_study_job_holder
from study_app.web import method_studies as method_study_pages, studies as study_pages

log = logging.getLogger("lasst.server")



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
    warm_upload_reader()
    yield


def _with_mounted_docs(application: FastAPI, mounted: dict[str, FastAPI]):
    """``application.openapi`` with the paths and schemas of the sub-applications mounted at
    each prefix, so the service keeps one OpenAPI document."""
    def openapi() -> dict[str, Any]:
        if application.openapi_schema is None:
            doc = get_openapi(title=application.title, version=application.version,
                              description=application.description, routes=application.routes)
            for prefix, sub in mounted.items():
                part = sub.openapi()
                doc["paths"].update({prefix + path: item for path, item in part["paths"].items()})
                schemas = doc.setdefault("components", {}).setdefault("schemas", {})
                schemas.update(part.get("components", {}).get("schemas", {}))
            application.openapi_schema = finish_document(doc)
        return application.openapi_schema

    return openapi


def create_app() -> FastAPI:
    register_study_job_holder()  # a delete across domains asks the study what it shows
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
    add_json_handlers(application)
    install_request_guards(application)

    guarded = {"dependencies": [Depends(require_access)], "responses": API_ERRORS}
    application.include_router(health_router, responses=error_responses(503))
    application.include_router(scenes_router, **guarded)
    application.include_router(jobs_router, **guarded)
    application.include_router(experiments_router, **guarded)
    application.include_router(results_router, **guarded)
    application.include_router(method_studies_router, responses=API_ERRORS)
    application.include_router(deletion_router, **guarded)
    application.include_router(shares_router, **guarded)
    # A share link's token is its own credential: no sign-in, GET only.
    application.include_router(shared_router, responses=error_responses(404, 422, 429, 503))
    application.include_router(studies_router, responses=API_ERRORS)
    study = mount_study(application)
    mount_webapp(application, (method_study_pages.router, study_pages.router))
    application.openapi = _with_mounted_docs(application, {"/study": study})
    mount_api_docs(application)
    return application


app = create_app()
