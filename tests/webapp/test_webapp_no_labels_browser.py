"""A scan without labels, through the web app alone, in headless Chromium on the real service.

The scan (``lasst.testing.synthetic_scans``, vertex colours) carries real scans' hard cases: a floor
warped by 7 cm, scanner noise, a doorway onto a corridor scanned beyond it and a wardrobe flush
against a wall. It is uploaded with no labels file: the form suggests predicting floor, walls and
ceiling, the scene page shows the predicted classes and their confidence in 3D and says how they
were made, tells how to configure a segmenter (none is configured here), offers only the masks
that run, and a job on the floor reaches Done. Every link those pages show must answer, and a
second upload with no labels at all offers only the whole-room job, which runs too.
"""
from __future__ import annotations

import time

import pytest

from lasst_server_testlib import FAST_OPTIONS, TOKEN
from test_study_browser import CHROMIUM, CHROMIUM_ARGS, _drawn_fraction, _need_browser  # noqa: F401
from test_webapp_browser import _shoot, chromium_page, shot_dir  # noqa: F401

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def unlabelled_scan(tmp_path_factory):
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_ply

    room = make_scan_room(seed=3, step=0.25, noise=0.01, warp=0.07, doorway=True,
                          wardrobe=True)
    path = write_scan_ply(room, tmp_path_factory.mktemp("scan") / "my_kitchen.ply",
                          textured=False)
    return room, path


def _links_answer(page, context, base: str) -> list[str]:
    """Every same-site link on the page, fetched with the session: those that fail."""
    hrefs = page.eval_on_selector_all("a[href]", "els => els.map(e => e.getAttribute('href'))")
    bad = []
    for href in sorted(set(hrefs)):
        if not href.startswith("/"):
            continue
        r = context.request.get(base + href, max_redirects=0)
        if r.status >= 400:
            bad.append(f"{href} -> {r.status}")
    return bad


def _mask_values(page) -> list[str]:
    return page.eval_on_selector_all("#mask option", "els => els.map(e => e.value)")


def _wait_done(page) -> str:
    status = page.locator("#job-status [data-role='status']")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        text = status.inner_text()
        if text in ("Done", "Failed", "Cancelled"):
            return text
        page.wait_for_timeout(200)
    return status.inner_text()


def _submit_job(page, category: str, prompt: str) -> None:
    page.get_by_label("Category 1", exact=True).select_option(category)
    if page.get_by_label("Category 2", exact=True).count():
        page.get_by_label("Category 2", exact=True).select_option("")
        page.get_by_label("Prompt 2", exact=True).fill("")
    page.get_by_label("Prompt 1", exact=True).fill(prompt)
    page.get_by_label("Iterations per category").fill("4")
    page.get_by_label("Seed").fill("1")
    page.get_by_label("Other settings").fill(
        "\n".join(f"{k} = {v}" for k, v in FAST_OPTIONS.items()))
    page.get_by_role("button", name="Start the job").click()


def test_scan_without_labels_reaches_a_finished_job(webapp_service, unlabelled_scan, shot_dir):
    _need_browser()
    from playwright.sync_api import expect

    room, mesh = unlabelled_scan
    base = webapp_service.base_url
    with chromium_page() as (context, page):
        page.goto(f"{base}/app/login")
        page.get_by_label("API token").fill(TOKEN)
        page.get_by_role("button", name="Sign in").click()
        page.wait_for_url(f"{base}/app/scenes")

        # --- the upload form suggests the prediction when no labels file is given -----------
        expect(page.get_by_role("group", name="Labels come from")).to_be_visible()
        expect(page.get_by_label("predict floor, walls and ceiling from the geometry")
               ).to_be_checked()
        assert page.eval_on_selector("input[name='labels_source']:checked", "e => e.value") \
            == "auto"
        assert _links_answer(page, context, base) == []
        _shoot(page, shot_dir, "nolabels-upload")
        page.get_by_label("Mesh (PLY, OBJ, GLB or glTF)").set_input_files(str(mesh))
        page.get_by_label("Name (optional)").fill("Kitchen scan")
        page.get_by_role("button", name="Upload").click()
        page.wait_for_url(f"{base}/app/scenes/*", timeout=60_000)
        scene_id = page.url.rsplit("/", 1)[1]

        # --- the scene page: predicted structure in 3D, with its confidence ------------------
        page.wait_for_selector("body[data-ready='1']")
        expect(page.locator("#labels-predicted")).to_contain_text(
            "These labels were predicted, not uploaded")
        expect(page.locator("#labels-predicted")).to_contain_text(
            "floor, walls and ceiling from the geometry")
        for name in ("floor", "wall", "ceiling"):
            expect(page.locator(".legend-item", has_text=name).first).to_be_visible()
        for warning in page.locator(".warning").all_inner_texts():
            assert "mesh.ply" not in warning and "staging" not in warning, warning
        by_category = page.locator("#scene-canvas").screenshot()
        assert _drawn_fraction(by_category) > 0.05
        found = webapp_service.client.get(f"/scenes/{scene_id}/predicted-structure").json()
        conf = found["confidence"]
        below = sum(c < 0.5 for c in conf) / len(conf)
        shown = "0 %" if below == 0 else ("< 0.1 %" if below < 0.001 else f"{100 * below:.1f} %")
        expect(page.locator("#confidence-below")).to_contain_text(
            f"{shown} of the vertices are below 0.5 confidence")
        page.get_by_label("confidence", exact=True).check()
        page.wait_for_timeout(150)
        by_confidence = page.locator("#scene-canvas").screenshot()
        assert by_confidence != by_category, "colour by confidence changed nothing"
        # the marking itself (this room's labeller is sure nearly everywhere): below the
        # threshold magenta, above it from grey to green, by the page's own module
        marked = page.evaluate("""async () => {
            const m = await import('/app/lib/viewer.js');
            return Array.from(m.confidenceColors([0.2, 0.5, 1.0], 0.5)); }""")
        low, edge, sure = marked[0:3], marked[3:6], marked[6:9]
        assert low[0] > 0.6 and low[1] < 0.05 and low[2] > 0.15, low      # magenta
        assert abs(edge[0] - edge[1]) < 0.01 and abs(edge[1] - edge[2]) < 0.01, edge  # grey
        assert sure[1] > 2 * sure[0] and sure[1] > 2 * sure[2], sure      # green
        page.set_viewport_size({"width": 1280, "height": 800})
        page.screenshot(path=str(shot_dir / "nolabels-confidence-desktop.png"), full_page=True)
        page.get_by_label("category", exact=True).check()

        # no segmenter is configured: the page says how, and offers no action that would fail
        howto = page.locator("#segmenter-howto")
        expect(howto).to_contain_text("set LASST_SEGMENTER_MODEL to a CLIPSeg model")
        assert page.locator("#find-objects button, #find-objects form").count() == 0
        # only the masks this scene can run: it has no predicted-labels file
        assert _mask_values(page) == ["gt", "none"]
        add = page.get_by_role("button", name="Add a category")
        add.click()                           # floor, wall, ceiling: a third row, then no more
        expect(page.get_by_label("Category 3", exact=True)).to_be_visible()
        expect(add).to_be_hidden()
        page.get_by_role("button", name="Remove row 3").click()
        expect(add).to_be_visible()
        assert _links_answer(page, context, base) == []
        _shoot(page, shot_dir, "nolabels-scene")

        # --- a job on the floor, to Done -----------------------------------------------------
        _submit_job(page, "floor", "a wooden parquet floor")
        page.wait_for_url(f"{base}/app/jobs/*")
        assert _wait_done(page) == "Done"
        job_id = page.url.rsplit("/", 1)[1]
        api = webapp_service.client.get(f"/jobs/{job_id}").json()
        assert api["status"] == "succeeded" and list(api["prompts"]) == ["floor"], api
        assert _links_answer(page, context, base) == []

        # --- no labels at all (the labels file chosen, none given): the whole room ---------
        page.goto(f"{base}/app/scenes")
        page.get_by_label("Mesh (PLY, OBJ, GLB or glTF)").set_input_files(str(mesh))
        page.get_by_label("an uploaded labels file").check()
        page.get_by_label("Name (optional)").fill("Kitchen scan, no labels")
        page.get_by_role("button", name="Upload").click()
        page.wait_for_url(f"{base}/app/scenes/*", timeout=60_000)
        page.wait_for_selector("body[data-ready='1']")
        warnings = " ".join(page.locator(".warning").all_inner_texts())
        assert "my_kitchen.ply" in warnings and "mesh.ply" not in warnings, warnings
        expect(page.locator("#no-labels")).to_be_visible()
        expect(page.locator("#segmenter-howto")).to_contain_text("LASST_SEGMENTER_MODEL")
        assert _mask_values(page) == ["none"]
        # one thing to offer (the whole room): no second row that could only repeat it
        expect(page.get_by_role("button", name="Add a category")).to_be_hidden()
        _shoot(page, shot_dir, "nolabels-unlabelled")
        _submit_job(page, "floor", "white plaster")
        page.wait_for_url(f"{base}/app/jobs/*")
        assert _wait_done(page) == "Done"
