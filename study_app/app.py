"""The participants' side of the study as a sub-application, mounted at ``/study`` by the
composition root: the pages and endpoints of ``study_app.participant``, the viewer's static
files (``/study/static`` from the repository's ``static/``), three.js (``/study/vendor/three``),
the security headers of its pages and its own exception handlers: a service error met by a
page answers an HTML page with the error's status, the choice endpoint and the meshes answer
the API's JSON.
"""
from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import HTMLResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.routing import Route
from starlette.middleware.gzip import GZipMiddleware

from server.core.errors import ServiceError
from server.core.headers import SecurityHeaders, page_csp
from server.core.schemas import error_responses
from server.core.http import add_json_handlers, error_json
from server.core.threejs import STATIC_DIR, mount_three
from study_app import participant
from study_app.participant import IMPORT_MAP, PREFIX, TEMPLATES


def _wants_html(request: Request) -> bool:
    path = request.url.path
    return (not path.endswith(("/choice", "/no-webgl"))
            and not any(k in path for k in ("/asset/", "/room/", "/colors/"))
            and "text/html" in request.headers.get("accept", ""))


async def _service_error(request: Request, exc: ServiceError) -> Response:
    if not _wants_html(request):
        return error_json(exc.status_code, exc.detail)
    return HTMLResponse(TEMPLATES.get_template("error.html").render(
        title="Room style study", message=exc.detail), status_code=exc.status_code,
        headers={"Cache-Control": "no-store"})


def _secured(app):
    """``app`` answering with the headers of the study's pages (on every answer)."""
    return SecurityHeaders(app, csp=page_csp([IMPORT_MAP]), referrer="no-referrer",
                           every_answer=True)


def create_app() -> FastAPI:
    """The ``/study`` sub-application; its routes join the service's OpenAPI document through
    ``server.app``."""
    app = FastAPI(title="lasst study participants", docs_url=None, redoc_url=None,
                  responses=error_responses(400, 403, 404, 409, 410, 413, 415, 422, 429, 503, 507))
    add_json_handlers(app)
    app.add_exception_handler(ServiceError, _service_error)
    app.add_middleware(SecurityHeaders, csp=page_csp([IMPORT_MAP]), referrer="no-referrer",
                       every_answer=True)
    # Pages, scripts and three.js compressed; a room and its colour payloads set their own
    # Content-Encoding, which this leaves alone.
    app.add_middleware(GZipMiddleware, minimum_size=500)
    app.mount("/static", StaticFiles(directory=str(STATIC_DIR)), name="study-static")
    mount_three(app, "/vendor/three", "three", "the study viewer")
    app.include_router(participant.router)
    return app


def mount(parent: FastAPI) -> FastAPI:
    """Mount the participants' sub-application at ``/study``; returns it (for its OpenAPI).
    ``/study`` itself, which a mount does not match, answers 404 with the study's headers."""
    sub = create_app()
    parent.router.routes.append(Route(PREFIX, _secured(error_json(
        404, "no study here: open the link your study gave you")), include_in_schema=False))
    parent.mount(PREFIX, sub, name="study")
    return sub
