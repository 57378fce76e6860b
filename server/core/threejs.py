"""three.js for the service's pages, from the npm package (``npm ci``; a wheel carries a copy).

The study's participant pages and the researchers' web app each import three.js from a prefix of
their own (``/study/vendor/three``, ``/app/vendor/three``), so that each page's import map and
Content-Security-Policy name only its own paths; both are served by :func:`mount_three`.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from server.core.assets import locate

log = logging.getLogger("lasst.server")

#: The front-end modules (``static/``): the service's one viewer module (``viewer.js`` with
#: ``shared/``), the study's trial script and styles; served by the study and the web app under
#: their prefixes.
STATIC_DIR = locate("static")


def import_map(prefix: str) -> str:
    """The inline import map of a page that imports three.js from ``prefix`` (its exact text is
    what the page's Content-Security-Policy allows by hash)."""
    return json.dumps({"imports": {"three": f"{prefix}/build/three.module.js",
                                   "three/addons/": f"{prefix}/jsm/"}})


def node_modules_dir() -> Path:
    """The npm packages' directory: ``$LASST_NODE_MODULES`` (the settings' ``node_modules``),
    else the wheel's bundled copy or the checkout's ``node_modules`` (``server.core.assets``)."""
    from server.core.settings import get_settings

    return get_settings().node_modules or locate("node_modules")


async def _three_missing(request: Request) -> Response:
    return JSONResponse({"detail": "three.js is not installed on the server: run `npm ci` in "
                                   "the repository root"}, status_code=503)


def mount_three(app: FastAPI, prefix: str, name: str, used_by: str) -> bool:
    """Serve three.js under ``<prefix>/build`` and its add-ons under ``<prefix>/jsm``.

    Without the npm package every path under ``prefix`` answers 503 with how to install it (a
    page still loads and says what is missing) and a warning naming ``used_by`` is logged.
    Returns whether three.js was found.
    """
    three = node_modules_dir() / "three"
    if (three / "build" / "three.module.js").is_file():
        app.mount(f"{prefix}/build", StaticFiles(directory=str(three / "build")),
                  name=f"{name}-build")
        app.mount(f"{prefix}/jsm", StaticFiles(directory=str(three / "examples" / "jsm")),
                  name=f"{name}-jsm")
        return True
    log.warning("three.js not found under %s: %s needs `npm ci`", three, used_by)
    app.add_api_route(prefix + "/{path:path}", _three_missing, include_in_schema=False)
    return False
