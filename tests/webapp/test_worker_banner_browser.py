"""The web app's banner (an element with role="alert") in Chromium, with real worker processes:
on every signed-in page while no worker runs, and while the only worker cannot load its CLIP
model (each with its fix in one line); gone once a worker has loaded its model."""
from __future__ import annotations

import re

import pytest

from lasst_server_testlib import TOKEN, migrated_api, wait_health, worker_factory_for
from test_study_browser import _need_browser
from test_webapp_browser import chromium_page

pytestmark = pytest.mark.browser

PAGES = ("/app/scenes", "/app/jobs", "/app/experiments", "/app/studies")
MISSING = "openai/clip-vit-base-patch32"


@pytest.fixture()
def bare_service(webapp_clip, tmp_path):
    """The service on SQLite and its SQLite broker with no worker."""
    data = tmp_path / "data"
    data.mkdir()
    with migrated_api(data, webapp_clip, f"sqlite:///{data / 'lasst.sqlite3'}",
                      f"sqla+sqlite:///{data / 'broker.sqlite3'}", tmp_path) as service:
        yield service


def _banner_on_every_page(page, base: str, *words: str) -> None:
    from playwright.sync_api import expect

    for path in PAGES:
        page.goto(base + path)
        alert = page.get_by_role("alert")
        expect(alert).to_have_count(1)
        for w in words:
            expect(alert).to_contain_text(w)


def test_banner_while_no_worker_can_run_jobs(bare_service, tmp_path):
    _need_browser()
    from playwright.sync_api import expect

    s = bare_service
    base = s.base_url
    with chromium_page() as (context, page), worker_factory_for(s, tmp_path) as make_worker:
        page.goto(f"{base}/app/login")
        expect(page.get_by_role("alert")).to_have_count(0)  # signed out: nothing to say yet
        page.get_by_label("API token").fill(TOKEN)
        page.get_by_role("button", name="Sign in").click()
        page.wait_for_url(f"{base}/app/scenes")

        # no worker at all
        _banner_on_every_page(page, base, "No worker is running", "lasst worker")

        # a worker whose model cannot be loaded
        empty_cache = tmp_path / "hf-home"
        empty_cache.mkdir()
        bad = make_worker(LASST_CLIP_MODEL=MISSING, HF_HOME=str(empty_cache))
        wait_health(s, lambda h: any(w["model_status"] == "failed" for w in h["workers"]))
        _banner_on_every_page(page, base, f"No worker can load the CLIP model '{MISSING}'",
                              "LASST_CLIP_MODEL", "restart the workers")
        text = page.get_by_role("alert").inner_text()
        assert "`" not in text, text
        bad.stop()
        wait_health(s, lambda h: not h["workers"], timeout=30)

        # a worker with a loadable model: no banner anywhere
        make_worker()
        wait_health(s, lambda h: any(w["model_status"] == "loaded" for w in h["workers"]))
        for path in PAGES:
            page.goto(base + path)
            expect(page.get_by_role("heading", level=1)).to_be_visible()
            expect(page.get_by_role("alert")).to_have_count(0)
            assert not re.search("No worker", page.content())
