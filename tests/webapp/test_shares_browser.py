"""Share links and the runs view, in Chromium against the real service and worker.

Signed in, the researcher makes a share link on a finished job's page; a second browser context,
never signed in, opens it and sees the job read-only (the 3D views, the loss curve, the pictures;
no form, no button that changes anything), every request of it going through the link's own
routes; revoked from the job page, the link answers 404. A link past its expiry answers 404 too.
The runs view filters jobs by a setting and shows two side by side, the differing setting marked.
"""
from __future__ import annotations

import datetime as dt
import re

import pytest
import sqlalchemy as sa

from lasst_server_testlib import TOKEN
from test_study_browser import _need_browser
from test_webapp_browser import chromium_page

pytestmark = pytest.mark.browser

CLOSED = "this share link does not exist, was revoked or has expired"


def _sign_in(page, base: str) -> None:
    page.goto(f"{base}/app/scenes")
    page.get_by_label("API token").fill(TOKEN)
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_url(f"{base}/app/scenes")


def _done_job(service, room, **kw) -> dict:
    _, mesh, labels = room
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return _job_on(service, r.json()["id"], **kw)


def _job_on(service, scene_id: str, **kw) -> dict:
    r = service.post_job(scene_id, {"floor": "a wooden floor"}, iterations=3, **kw)
    assert r.status_code == 202, r.text
    return service.wait_status(r.json()["id"], ("succeeded",), timeout=180)


def test_share_link_opens_read_only_signed_out_and_404s_after_revoking(webapp_service, small_room):
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    job = _done_job(s, small_room)
    base = s.base_url
    with chromium_page() as (context, page):
        _sign_in(page, base)
        page.goto(f"{base}/app/jobs/{job['id']}")
        panel = page.locator("#share-panel")
        panel.get_by_label("The link works for").select_option("86400")
        panel.get_by_role("button", name="Make a share link").click()
        link = panel.get_by_label("The new link")
        expect(link).to_have_value(re.compile(rf"^{re.escape(base)}/app/shared/[\w-]{{43}}$"))
        url = link.input_value()
        expect(panel.locator("#share-list tbody tr")).to_have_count(1)
        expect(panel.locator("#share-list tbody tr").first).to_have_attribute("data-state", "active")

        # --- a co-author, never signed in --------------------------------------------------
        guest = context.browser.new_context(viewport={"width": 1280, "height": 800})
        try:
            visitor = guest.new_page()
            asked: list[str] = []
            visitor.on("request", lambda r: asked.append(r.url))
            r = visitor.goto(url)
            assert r.status == 200
            expect(visitor.get_by_role("heading", name=f"Job {job['id'][:8]}")).to_be_visible()
            visitor.wait_for_function("document.body.dataset.ready === '1'")
            visitor.wait_for_function("Number(document.querySelector('#loss-chart').dataset.count) > 0")
            assert visitor.evaluate("window.sharedPage.views.length") == 2
            for img in ("Six fixed views of the room before restyling", "The same six views after restyling"):
                visitor.get_by_alt_text(img).evaluate("el => el.decode()")
            expect(visitor.locator("#report tbody tr")).to_have_count(1)
            # read-only: nothing to submit, no sign-out, no cancel, no "run again"
            assert visitor.locator("form").count() == 0
            assert visitor.locator("button[type=submit], input[type=submit]").count() == 0
            assert visitor.get_by_text(re.compile("Cancel|Run again|Delete")).count() == 0
            assert not [c for c in guest.cookies() if c["name"] == "lasst_app_session"]
            token = url.rsplit("/", 1)[1]
            data = [u.removeprefix(base) for u in asked
                    if u.startswith(base) and not re.match(r"/app/(static|lib|vendor)/", u.removeprefix(base))]
            assert data and all(p.startswith((f"/app/shared/{token}", f"/shared/{token}/")) for p in data), data
            assert any(p.endswith("/result.glb") for p in data), data

            # --- revoked on the job page: the link opens nothing ---------------------------
            page.get_by_role("button", name=re.compile("^Revoke the link")).click()
            expect(panel.locator("#share-list tbody tr").first).to_have_attribute("data-state", "revoked")
            expect(panel.locator("#share-status")).to_contain_text("revoked")
            r = visitor.goto(url)
            assert r.status == 404
            expect(visitor.locator("main")).to_contain_text(CLOSED)
            r = visitor.goto(f"{base}/shared/{token}/jobs/{job['id']}/result.glb")
            assert r.status == 404
        finally:
            guest.close()


def test_an_expired_share_link_answers_404(webapp_service, small_room):
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    job = _done_job(s, small_room)
    made = s.client.post("/shares", json={"kind": "job", "target_id": job["id"],
                                          "lifetime_s": 120}).json()
    url = f"{s.base_url}{made['url']}"
    with chromium_page() as (context, page):
        assert page.goto(url).status == 200
        expect(page.locator("#shared-note")).to_contain_text("read-only")
        # two minutes on, as far as the link is concerned
        engine = sa.create_engine(s.db_url)
        try:
            with engine.begin() as conn:
                conn.execute(sa.text("UPDATE shares SET expires_at = :t WHERE id = :id"),
                             {"t": dt.datetime.now(dt.timezone.utc) - dt.timedelta(seconds=1),
                              "id": made["id"]})
        finally:
            engine.dispose()
        r = page.goto(url)
        assert r.status == 404
        expect(page.locator("main")).to_contain_text(CLOSED)
    listed = s.client.get("/shares", params={"target_id": job["id"]}).json()["items"]
    assert [x["state"] for x in listed] == ["expired"]


def test_runs_view_filters_by_a_setting_and_compares_two_jobs(webapp_service, small_room):
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    hsv = _done_job(s, small_room, regularization="hsv")
    scene_id = hsv["scene_id"]
    rgb = _job_on(s, scene_id, regularization="rgb")
    base = s.base_url
    with chromium_page() as (context, page):
        _sign_in(page, base)
        page.get_by_role("link", name="Runs", exact=True).click()
        page.wait_for_url(f"{base}/app/runs")
        page.get_by_label("Scene").select_option(scene_id)
        page.get_by_label("Settings").fill("regularization=rgb")
        page.get_by_role("button", name="Filter").click()
        rows = page.locator("#run-list tbody tr")
        expect(rows).to_have_count(1)
        expect(rows.first).to_have_attribute("data-job", rgb["id"])
        # a filter that names no setting says so
        page.get_by_label("Settings").fill("colour=red")
        page.get_by_role("button", name="Filter").click()
        expect(page.locator("#filter-error")).to_contain_text("'colour' is not a setting")

        page.get_by_label("Settings").fill("")
        page.get_by_role("button", name="Filter").click()
        expect(rows).to_have_count(2)
        page.get_by_label(f"Compare job {hsv['id'][:8]}").check()
        page.get_by_label(f"Compare job {rgb['id'][:8]}").check()
        page.get_by_role("button", name="Compare the ticked jobs").click()
        diff = page.locator("#settings-diff")
        expect(diff.locator("thead th")).to_have_count(3)
        # one column per job, in the list's order (newest first)
        shown = [hsv if t == hsv["id"][:8] else rgb for t in diff.locator("thead th a").all_inner_texts()]
        assert {j["id"] for j in shown} == {hsv["id"], rgb["id"]}
        expect(diff.locator("tr[data-setting='regularization']")).to_have_attribute("data-differs", "1")
        expect(diff.locator("tr[data-setting='regularization'] td")).to_have_text(
            [j["settings"]["regularization"] for j in shown])
        for same in ("iterations", "seed", "sampling", "mask"):
            expect(diff.locator(f"tr[data-setting='{same}']")).to_have_attribute("data-differs", "0")
        assert diff.locator("tr[data-differs='1']").count() == 1
        clips = diff.locator("td[data-role='clip']").all_inner_texts()
        assert clips == [f"{j['clip_score']:.4f}" for j in shown], clips
        page.get_by_label("Show only the settings that differ").check()
        expect(diff.locator("tr[data-setting='seed']")).to_be_hidden()
        expect(diff.locator("tr[data-setting='regularization']")).to_be_visible()
        page.wait_for_function("document.body.dataset.ready === '1'")
        page.wait_for_function("window.runsView.lossDraws === 2")
        assert page.evaluate("window.runsView.views.length") == 2
        for job in (hsv, rgb):
            assert int(page.locator(f"#loss-{job['id']}").get_attribute("data-count")) == 3
