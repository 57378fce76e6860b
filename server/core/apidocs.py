"""The API's documentation pages, ``/docs`` (Swagger UI) and ``/redoc`` (Redoc), from local files.

FastAPI's own pages load their script, styles, favicon and fonts from third-party hosts, so
offline (or behind a firewall) they are blank. These pages are the same HTML
(``get_swagger_ui_html``, ``get_redoc_html``) pointing at the npm packages the repository pins
(``swagger-ui-dist``, ``redoc``, installed by ``npm ci``), served under ``/docs/assets/``: the
browser fetches nothing from anywhere but this service. Swagger UI's online validator badge is
off (it would send the document to a third party), and so are Redoc's web fonts; Redoc's bundle
names one image on its vendor's host (the "API docs by Redocly" logo, drawn unconditionally), so
it is served with that address replaced by an inline transparent image.

Without the npm packages each page answers 503 with how to install them.
"""
from __future__ import annotations

import logging
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, JSONResponse, Response

from server.core.assets import DOC_ASSETS
from server.core.threejs import node_modules_dir

log = logging.getLogger("lasst.server")

ASSETS_PREFIX = "/docs/assets"
#: URL name under ``ASSETS_PREFIX`` -> (npm package, the file inside it).
ASSETS = DOC_ASSETS
MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".png": "image/png"}
#: Addresses inside an asset the browser would fetch, and what the served copy says instead.
REWRITES: dict[str, tuple[tuple[bytes, bytes], ...]] = {
    "redoc.standalone.js": ((b"https://cdn.redoc.ly/redoc/logo-mini.svg",
                             b"data:image/gif;base64,R0lGODlhAQABAIAAAAAAAP///yH5BAEAAAAALAAAAAABAAEAAAIBRAA7"),),
}
_rewritten: dict[tuple[str, float], bytes] = {}


def asset_path(name: str) -> Path:
    package, inside = ASSETS[name]
    return node_modules_dir() / package / inside


def _rewritten_asset(name: str, path: Path) -> bytes:
    """The asset with ``REWRITES`` applied, read once per file version."""
    key = (name, path.stat().st_mtime)
    body = _rewritten.get(key)
    if body is None:
        body = path.read_bytes()
        for old, new in REWRITES[name]:
            if old not in body:
                log.warning("%s no longer contains %s: check what it fetches", path, old.decode())
            body = body.replace(old, new)
        _rewritten.clear()
        _rewritten[key] = body
    return body


def _missing(names: list[str]) -> Response | None:
    """A 503 naming the npm packages whose files are absent, or None when all are there."""
    absent = sorted({ASSETS[n][0] for n in names if not asset_path(n).is_file()})
    if not absent:
        return None
    return JSONResponse(status_code=503, content={
        "detail": f"the API documentation needs the npm package(s) {', '.join(absent)}, which "
                  f"are not installed on the server: run `npm ci` in the repository root"})


def _openapi_url(app: FastAPI, request: Request) -> str:
    # Behind a proxy that mounts the service under a prefix, the page must ask for the document
    # under that prefix too (as FastAPI's own pages do).
    return request.scope.get("root_path", "").rstrip("/") + (app.openapi_url or "/openapi.json")


def _asset_url(request: Request, name: str) -> str:
    return f"{request.scope.get('root_path', '').rstrip('/')}{ASSETS_PREFIX}/{name}"


def mount_api_docs(app: FastAPI) -> None:
    """Add ``/docs``, ``/redoc`` and their assets to ``app`` (built with ``docs_url=None`` and
    ``redoc_url=None``, so FastAPI's third-party pages are not there). Logs a warning when the npm
    packages are missing; the pages then answer 503 saying so."""
    missing = [n for n in ASSETS if not asset_path(n).is_file()]
    if missing:
        log.warning("API documentation assets not found under %s (%s): /docs and /redoc need "
                    "`npm ci`", node_modules_dir(), ", ".join(missing))
    title = app.title

    async def swagger_ui(request: Request) -> Response:
        problem = _missing(["swagger-ui-bundle.js", "swagger-ui.css"])
        if problem is not None:
            return problem
        return get_swagger_ui_html(
            openapi_url=_openapi_url(app, request), title=f"{title} - Swagger UI",
            swagger_js_url=_asset_url(request, "swagger-ui-bundle.js"),
            swagger_css_url=_asset_url(request, "swagger-ui.css"),
            swagger_favicon_url=_asset_url(request, "favicon.png"),
            swagger_ui_parameters={"validatorUrl": None})

    async def redoc(request: Request) -> Response:
        problem = _missing(["redoc.standalone.js"])
        if problem is not None:
            return problem
        return get_redoc_html(
            openapi_url=_openapi_url(app, request), title=f"{title} - ReDoc",
            redoc_js_url=_asset_url(request, "redoc.standalone.js"),
            redoc_favicon_url=_asset_url(request, "favicon.png"), with_google_fonts=False)

    async def asset(name: str) -> Response:
        if name not in ASSETS:
            return JSONResponse(status_code=404, content={"detail": "no such documentation asset"})
        path = asset_path(name)
        if not path.is_file():
            return _missing([name])
        headers = {"Cache-Control": "public, max-age=3600"}
        if name in REWRITES:
            return Response(_rewritten_asset(name, path), media_type=MEDIA_TYPES[path.suffix],
                            headers=headers)
        return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], headers=headers)

    app.add_api_route("/docs", swagger_ui, methods=["GET"], include_in_schema=False)
    app.add_api_route("/redoc", redoc, methods=["GET"], include_in_schema=False)
    app.add_api_route(ASSETS_PREFIX + "/{name}", asset, methods=["GET"], include_in_schema=False)


def finish_document(doc: dict) -> dict:
    """The assembled OpenAPI document with the error body every route declares and the links."""
    from server.core.schemas import ErrorResponse

    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    schemas.setdefault("ErrorResponse", ErrorResponse.model_json_schema())
    return add_links(doc)


#: Collections whose items are also reached under another prefix: a study's participant pages.
ALSO_UNDER = {"/studies": ("/study",)}


def add_links(doc: dict) -> dict:
    """OpenAPI links from each create to what reads, downloads or deletes what it made: a
    ``POST <collection>`` whose answer has an ``id`` links to every operation under
    ``<collection>/{<param>}``, with ``<param>`` taken from the answer's ``id`` (so a client, or
    Schemathesis's stateful phase, can follow ``POST /scenes`` to ``GET /scenes/{scene_id}``)."""
    paths = doc.get("paths", {})
    for path, item in paths.items():
        create = item.get("post")
        if create is None:
            continue
        targets = []
        for other, other_item in paths.items():
            prefix = next((p for p in (path, *ALSO_UNDER.get(path, ())) if other.startswith(p + "/{")),
                          None)
            if prefix is None:
                continue
            rest = other[len(prefix):]
            param = rest[2:rest.index("}")]
            for method, op in other_item.items():
                if isinstance(op, dict) and op.get("operationId"):
                    targets.append((op["operationId"], param))
        if not targets:
            continue
        for status, response in create.get("responses", {}).items():
            if not status.startswith("2"):
                continue
            links = response.setdefault("links", {})
            for operation_id, param in targets:
                links[operation_id] = {"operationId": operation_id,
                                       "parameters": {param: "$response.body#/id"}}
    return doc
