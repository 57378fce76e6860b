"""The HTML skeleton that the study's participant pages and the researchers' web app share.

``page.html`` (in ``server/core/templates``) holds the doctype, the head every page needs and the
body; each domain's ``base.html`` extends it, filling the blocks ``referrer`` (the Referrer-Policy
of its pages), ``title``, ``page_head`` (its stylesheet, and a ``head`` block for its pages),
``body_attrs`` and ``body``.
"""
from __future__ import annotations

from pathlib import Path

from fastapi.templating import Jinja2Templates

CORE_TEMPLATES_DIR = Path(__file__).resolve().parent / "templates"


def page_templates(*directories: Path) -> Jinja2Templates:
    """The templates of one front end, found in ``directories`` in order, then ``page.html``
    here."""
    return Jinja2Templates(directory=[*map(str, directories), str(CORE_TEMPLATES_DIR)])
