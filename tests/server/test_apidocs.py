"""``/docs`` and ``/redoc`` work with no network: the pages and their assets come from the
service itself (the npm packages ``swagger-ui-dist`` and ``redoc``), checked in Debian's headless
Chromium with every request to a host other than the service aborted and recorded, and on the
HTML itself (no URL of another host)."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import httpx
import pytest

from lasst_server_testlib import REPO, base_env, start_api, stop_proc

sys.path.insert(0, str(REPO / "tests" / "study_app"))
from test_study_browser import CHROMIUM, CHROMIUM_ARGS, _need_browser  # noqa: E402

#: Any absolute URL (``http://``, ``https://``, protocol-relative ``//host``) in an attribute
#: or a script of the page.
ABSOLUTE_URL = re.compile(r"""(?:https?:)?//([A-Za-z0-9.-]+)""")


@pytest.fixture(scope="module")
def docs_service(tmp_path_factory):
    data = tmp_path_factory.mktemp("docs-data")
    # The embedded defaults (SQLite in the data directory); the pages need no database.
    env = base_env(data, data / "no-clip-needed", LASST_API_TOKEN="docs-token-0123456789")
    proc, url = start_api(env, data / "api.log")
    try:
        yield url
    finally:
        stop_proc(proc)


def _hosts(html: str) -> set[str]:
    # The Swagger page's script says `url: '/openapi.json'`; only host-bearing URLs count.
    return {m.group(1) for m in ABSOLUTE_URL.finditer(html) if "." in m.group(1)}


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_docs_html_names_no_other_host(docs_service, path):
    r = httpx.get(docs_service + path, timeout=30)
    assert r.status_code == 200, r.text
    assert _hosts(r.text) == set(), r.text
    assets = re.findall(r'(?:src|href)="([^"]+)"', r.text)
    assert assets and all(a.startswith("/docs/assets/") for a in assets), assets
    for asset in assets:
        got = httpx.get(docs_service + asset, timeout=30)
        assert got.status_code == 200 and len(got.content) > 500, (asset, got.status_code)


def test_hosts_sees_a_cdn_url():
    assert _hosts('<script src="https://cdn.jsdelivr.net/npm/x.js"></script>') == {
        "cdn.jsdelivr.net"}
    assert _hosts("<link href='//fonts.googleapis.com/css'>") == {"fonts.googleapis.com"}


def test_unknown_asset_is_404(docs_service):
    assert httpx.get(docs_service + "/docs/assets/package.json", timeout=30).status_code == 404


def only_the_service(service_url: str, blocked: list[str]):
    """A Playwright route handler that lets requests to ``service_url`` through and aborts (and
    records in ``blocked``) every request to any other host."""
    def route(route):
        if route.request.url.startswith(service_url + "/"):
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort("internetdisconnected")
    return route


def assert_docs_render_offline(service_url: str) -> None:
    """``/docs`` and ``/redoc`` of the service at ``service_url`` render in Chromium with every
    request to another host aborted, and ask for nothing elsewhere."""
    _need_browser()
    from playwright.sync_api import sync_playwright

    blocked: list[str] = []
    problems: list[str] = []

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 800})
            context.route("**/*", only_the_service(service_url, blocked))
            page = context.new_page()
            page.set_default_timeout(60_000)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)

            page.goto(service_url + "/docs")
            page.wait_for_selector(".opblock")
            operations = page.locator(".opblock").count()
            summaries = page.locator(".opblock-summary-path").all_inner_texts()
            assert operations >= 10, operations
            assert any("/scenes" in s for s in summaries), summaries
            assert page.locator(".info .title").inner_text().startswith("lasst job service")

            page.goto(service_url + "/redoc")
            # Redoc renders a heading per operation once the document is parsed.
            page.wait_for_selector("h2 >> text=Upload a labelled mesh")
            assert page.locator("h1").first.inner_text().startswith("lasst job service")
            assert page.locator("h2").count() >= 10
        finally:
            browser.close()
    assert blocked == [], f"the documentation pages asked other hosts for: {blocked}"
    assert problems == [], problems


@pytest.mark.browser
def test_docs_render_offline_in_chromium(docs_service):
    assert_docs_render_offline(docs_service)
