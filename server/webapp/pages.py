"""What every page of the web app shares: its templates, the page answer, the sign-in of pages
(the service's one dependency, ``server.core.deps.require_access``), buttons and error pages.
The study's pages (``study_app.web``) are built on it too, with templates of their own that
extend this ``base.html``.

A page's route is declared with ``response_class=HTMLResponse``: signed out, the sub-application's
handler sends such a GET to the sign-in; any other signed-out GET answers 401 JSON and a signed-out
POST 403 (``server.webapp.app``).
"""
from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fastapi import Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates

from server.core.deps import Access
from server.core.errors import ServiceError
from server.core.pages import page_templates
from server.core.threejs import STATIC_DIR as FRONT_END_DIR, import_map

HERE = Path(__file__).resolve().parent
#: The web app's own scripts and styles (``/app/static``): the ``app/`` folder of the one
#: front-end folder.
STATIC_DIR = FRONT_END_DIR / "app"
TEMPLATES_DIR = HERE / "templates"
TEMPLATES = page_templates(TEMPLATES_DIR)
THREE_PREFIX = "/app/vendor/three"
IMPORT_MAP = import_map(THREE_PREFIX)


def page(request: Request, name: str, access: Access | None, status_code: int = 200,
         templates: Jinja2Templates = TEMPLATES, **ctx: Any) -> HTMLResponse:
    """The template ``name`` (of ``templates``) for the caller (its CSRF token in every form),
    never cached."""
    signed_in = access is not None and access.sign_in is not None
    if signed_in and "banner" not in ctx:
        # while no job can run, every signed-in page says so, with the fix
        from server.core.settings import get_settings
        from server.health.service import worker_banner

        ctx["banner"] = worker_banner(get_settings())
    resp = templates.TemplateResponse(
        request, name, {"csrf": access.csrf if access else "", "signed_in": signed_in,
                        "import_map": IMPORT_MAP, **ctx},
        status_code=status_code)
    resp.headers["Cache-Control"] = "no-store"
    return resp


class ShownAsPage(Exception):
    """A service error met while building a page or running a button: the error page answers."""

    def __init__(self, error: ServiceError, access: Access) -> None:
        super().__init__(error.detail)
        self.error, self.access = error, access


@contextmanager
def errors_as_page(access: Access) -> Iterator[Access]:
    """``with errors_as_page(access):``: a :class:`ServiceError` raised in the body shows the
    error page with its status (the data endpoints let it through, to the JSON answer)."""
    try:
        yield access
    except ServiceError as exc:
        raise ShownAsPage(exc, access) from exc


def see_other(url: str) -> RedirectResponse:
    return RedirectResponse(url, status_code=status.HTTP_303_SEE_OTHER)


async def button(access: Access, where: Callable[[Any], str], action: Callable,
                 *args: Any) -> Response:
    """A button's POST (its CSRF token already checked by the dependency): ``action(*args)``,
    then on to ``where(result)``; a service error shows the error page."""
    with errors_as_page(access):
        result = await run_in_threadpool(action, *args)
    return see_other(where(result))


def field(form, name: str) -> str | None:
    v = form.get(name)
    return v if isinstance(v, str) else None


def wants_json(request: Request) -> bool:
    return "application/json" in request.headers.get("accept", "")


def fmt(x: Any, digits: int = 4) -> str:
    """A table cell: a dash for nothing, floats to ``digits`` significant digits."""
    if x is None or x == "":
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)
