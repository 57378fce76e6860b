"""The web app as a sub-application, mounted at ``/app`` by the composition root.

Its own static files (``/app/static``, the ``static/app/`` folder of the repository's one
front-end folder; ``/app/lib``, ``static/`` itself with the service's one viewer module
``viewer.js``; three.js under ``/app/vendor/three``), the security headers of its pages
(``server.core.headers``), its routers by concern (``session``, ``scenes``, ``jobs``,
``experiments``; the study's pages, ``study_app.web``, are handed in by the composition root)
and its own exception handlers:

* signed out (the service's one dependency answered 401): a page's GET goes to the sign-in, any
  other GET answers 401 JSON, a POST 403 ("you are signed out");
* a CSRF refusal: 403, the error page (JSON for a script);
* a service error met by a page or a button: the error page with the error's status (the data
  endpoints answer the API's JSON).
"""
from __future__ import annotations

from urllib.parse import quote

from collections.abc import Sequence

from fastapi import APIRouter, FastAPI, Request
from fastapi.responses import HTMLResponse, Response
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.core import auth
from server.core.deps import SAFE_METHODS
from server.core.headers import SecurityHeaders, page_csp
from server.core.http import add_json_handlers, error_json, http_error
from server.core.threejs import STATIC_DIR as REPO_STATIC_DIR, mount_three
from server.webapp import experiments, jobs, runs, scenes, session, shared
from server.webapp.pages import (IMPORT_MAP, STATIC_DIR, THREE_PREFIX, ShownAsPage, page,
                                 see_other, wants_json)

PREFIX = "/app"


def _is_page(request: Request) -> bool:
    route = request.scope.get("route")
    return (request.method == "GET" and isinstance(route, APIRoute)
            and route.response_class is HTMLResponse)


def _error_page(request: Request, status_code: int, title: str, message: str, access=None
                ) -> Response:
    return page(request, "error.html", access, status_code=status_code, title=title,
                message=message)


async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
    if exc.status_code != 401:
        return await http_error(request, exc)
    if request.method not in SAFE_METHODS:
        refused = "you are signed out; sign in and try again"
        if wants_json(request):
            return error_json(403, refused)
        return _error_page(request, 403, "Refused", refused)
    if _is_page(request):
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        return see_other(f"{auth.LOGIN_PATH}?next={quote(auth.safe_next(target), safe='/')}")
    return error_json(401, "sign in first: open /app/login")


async def _shown_as_page(request: Request, exc: ShownAsPage) -> Response:
    return _error_page(request, exc.error.status_code, "Not available", exc.error.detail,
                       exc.access)


async def _csrf_refused(request: Request, exc: auth.CsrfError) -> Response:
    if wants_json(request):
        return error_json(403, str(exc))
    return _error_page(request, 403, "Refused", str(exc))


def create_app(routers: Sequence[APIRouter] = ()) -> FastAPI:
    """The ``/app`` sub-application (no OpenAPI document of its own: its routes are pages), with
    ``routers``, pages of a domain above the web app, after its own."""
    app = FastAPI(openapi_url=None, docs_url=None, redoc_url=None)
    add_json_handlers(app)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(ShownAsPage, _shown_as_page)
    app.add_exception_handler(auth.CsrfError, _csrf_refused)
    app.add_middleware(SecurityHeaders, csp=page_csp([IMPORT_MAP]), referrer="same-origin")
    app.mount("/static", StaticFiles(directory=str(STATIC_DIR)), name="app-static")
    app.mount("/lib", StaticFiles(directory=str(REPO_STATIC_DIR)), name="app-lib")
    mount_three(app, THREE_PREFIX.removeprefix(PREFIX), "app-three", "the web app's 3D views")
    for router in (*(m.router for m in (session, scenes, jobs, runs, experiments)), *routers,
                   shared.router):
        app.include_router(router, include_in_schema=False)
    return app


def mount(parent: FastAPI, routers: Sequence[APIRouter] = ()) -> None:
    """Mount the web app, with ``routers``, at ``/app`` on the service's app (``/app`` itself,
    which a mount does not match, goes to the scenes like ``/app/``)."""
    parent.add_api_route(PREFIX, session.home, include_in_schema=False)
    parent.mount(PREFIX, create_app(routers), name="webapp")
