"""One security-header middleware for every HTML page the service serves (the web app's and the
study's sub-applications each add it with their own policy).

A ``text/html`` answer gets a Content-Security-Policy (scripts only from this server plus the
page's inline import map, allowed by its hash; ``frame-ancestors 'none'``), ``X-Frame-Options:
DENY``, ``X-Content-Type-Options: nosniff`` and a Referrer-Policy; every other answer of the
sub-application gets ``nosniff``, or all of them with ``every_answer=True`` (the study's: its
errors, JSON or not, carry what its pages carry). Headers a route set itself are kept.
"""
from __future__ import annotations

import base64
import hashlib
from collections.abc import Iterable

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send


def script_hash(text: str) -> str:
    """The CSP source that allows one inline script with exactly this text."""
    return "'sha256-%s'" % base64.b64encode(hashlib.sha256(text.encode()).digest()).decode()


def page_csp(inline_scripts: Iterable[str] = ()) -> str:
    """The policy of a page whose scripts come from this server (and the given inline ones)."""
    scripts = " ".join(["'self'", *(script_hash(s) for s in inline_scripts)])
    return "; ".join([
        "default-src 'self'",
        f"script-src {scripts}",
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:",
        # three.js's GLTFLoader reads a GLB's embedded textures through blob: URLs with fetch()
        "connect-src 'self' blob:",
        "object-src 'none'",
        "base-uri 'none'",
        "form-action 'self'",
        "frame-ancestors 'none'",
    ])


class SecurityHeaders:
    """ASGI middleware: ``app.add_middleware(SecurityHeaders, csp=..., referrer=...)``."""

    def __init__(self, app: ASGIApp, csp: str, referrer: str = "same-origin",
                 every_answer: bool = False) -> None:
        self.app, self.csp, self.referrer = app, csp, referrer
        self.every_answer = every_answer

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers.setdefault("X-Content-Type-Options", "nosniff")
                if self.every_answer or headers.get("content-type", "").startswith("text/html"):
                    headers.setdefault("Content-Security-Policy", self.csp)
                    headers.setdefault("X-Frame-Options", "DENY")
                    headers.setdefault("Referrer-Policy", self.referrer)
            await send(message)

        await self.app(scope, receive, send_with_headers)
