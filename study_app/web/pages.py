"""The study pages' templates, beside the web app's (whose ``base.html`` they extend), and the
page answer over them."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import Request
from fastapi.responses import HTMLResponse

from server.core.deps import Access
from server.core.pages import page_templates
from server.webapp import pages as webapp_pages

TEMPLATES = page_templates(Path(__file__).resolve().parent / "templates",
                           webapp_pages.TEMPLATES_DIR)


def page(request: Request, name: str, access: Access | None, status_code: int = 200,
         **ctx: Any) -> HTMLResponse:
    """The study template ``name`` as every page of the web app answers (``webapp_pages.page``)."""
    return webapp_pages.page(request, name, access, status_code, templates=TEMPLATES, **ctx)
