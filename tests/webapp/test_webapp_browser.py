"""The web app as a researcher uses it, in Debian's headless Chromium against the real service.

Signs in, uploads a synthetic ScanNet-layout room (a broken upload first: its error inline),
looks at the room in 3D, starts a 2-category job with a tiny CLIP and watches its bar reach done
without a reload, compares original and result in 3D, downloads the OBJ, cancels a second job
and signs out. Every page is photographed at 1280x800 and 390x844 (into
``LASST_WEBAPP_SCREENSHOT_DIR`` when set, else a temporary folder).
"""
from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from lasst_server_testlib import FAST_OPTIONS, TOKEN
from test_study_browser import CHROMIUM, CHROMIUM_ARGS, _drag, _drawn_fraction, _need_browser

pytestmark = pytest.mark.browser

SIZES = {"desktop": (1280, 800), "phone": (390, 844)}


@pytest.fixture
def shot_dir(tmp_path) -> Path:
    d = Path(os.environ.get("LASST_WEBAPP_SCREENSHOT_DIR") or tmp_path / "screenshots")
    d.mkdir(parents=True, exist_ok=True)
    return d


def _shoot(page, shot_dir: Path, name: str) -> None:
    """Full-page screenshots at both sizes; the page must show no horizontal scrollbar."""
    for size, (w, h) in SIZES.items():
        page.set_viewport_size({"width": w, "height": h})
        page.wait_for_timeout(300)  # the 3D views re-render on resize
        page.screenshot(path=str(shot_dir / f"{name}-{size}.png"), full_page=True)
        overflow = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        assert overflow <= 1, f"{name} at {size}: the page is {overflow}px wider than the screen"
    page.set_viewport_size({"width": 1280, "height": 800})
    page.wait_for_timeout(200)
    assert TOKEN not in page.content(), f"the API token appears on the {name} page"


@contextmanager
def chromium_page():
    """Debian's headless Chromium with one context and page at 1280x800 (downloads accepted,
    60 s timeouts), closed on exit. The body must leave no uncaught error and no console error
    on the page, except refused requests' "Failed to load resource" (the tests check those
    themselves)."""
    from playwright.sync_api import sync_playwright

    problems: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 800},
                                          accept_downloads=True)
            page = context.new_page()
            page.set_default_timeout(60_000)
            page.on("console", lambda m: problems.append(m.text) if m.type == "error"
                    and not m.text.startswith("Failed to load resource") else None)
            page.on("pageerror", lambda e: problems.append(str(e)))
            yield context, page
        finally:
            browser.close()
    assert not problems, problems


def _canvas_fraction(page, selector: str) -> float:
    return _drawn_fraction(page.locator(selector).screenshot())


def _fill_job_form(page, prompts: list[str], iterations: int) -> None:
    for i, text in enumerate(prompts, 1):
        page.get_by_label(f"Prompt {i}", exact=True).fill(text)
    page.get_by_label("Iterations per category").fill(str(iterations))
    page.get_by_label("Seed").fill("1")
    page.get_by_label("Other settings").fill(
        "\n".join(f"{k} = {v}" for k, v in FAST_OPTIONS.items()))


def test_researcher_session(webapp_service, small_room, shot_dir, tmp_path):
    _need_browser()
    from playwright.sync_api import expect

    room, mesh, labels = small_room
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    base = webapp_service.base_url
    with chromium_page() as (context, page):
        refused: list[tuple[int, str]] = []
        # Refused requests are checked below, one by one.
        page.on("response", lambda r: refused.append((r.status, r.url.replace(base, "")))
                if r.status >= 400 else None)

        # --- sign in ---------------------------------------------------------------------
        page.goto(f"{base}/app/scenes")
        assert page.url.startswith(f"{base}/app/login")
        expect(page.get_by_role("heading", name="Sign in")).to_be_visible()
        _shoot(page, shot_dir, "login")
        page.get_by_label("API token").fill("wrong-token")
        page.get_by_role("button", name="Sign in").click()
        expect(page.get_by_role("alert")).to_contain_text("That is not this server's API token")
        page.get_by_label("API token").fill(TOKEN)
        page.get_by_role("button", name="Sign in").click()
        page.wait_for_url(f"{base}/app/scenes")
        expect(page.get_by_role("heading", name="Scenes", exact=True)).to_be_visible()
        assert TOKEN not in page.url
        cookies = {c["name"]: c for c in context.cookies()}
        session = cookies["lasst_app_session"]
        assert session["httpOnly"] and session["sameSite"] == "Strict"
        assert TOKEN not in session["value"]

        # --- a broken upload: the API's sentence inline --------------------------------------
        page.get_by_label("Mesh (PLY, OBJ, GLB or glTF)").set_input_files(str(bad))
        page.get_by_role("button", name="Upload").click()
        error = page.locator("#upload-error")
        expect(error).to_be_visible()
        message = error.inner_text().strip()
        assert "broken.ply" in message and "Traceback" not in message, message
        page.screenshot(path=str(shot_dir / "upload-error-desktop.png"))
        assert page.url == f"{base}/app/scenes"

        # --- the real upload, slowed down so that the bar visibly moves ----------------------
        cdp = context.new_cdp_session(page)
        cdp.send("Network.enable")
        cdp.send("Network.emulateNetworkConditions", {
            "offline": False, "latency": 20, "downloadThroughput": -1,
            "uploadThroughput": 60_000})
        page.get_by_label("Mesh (PLY, OBJ, GLB or glTF)").set_input_files(str(mesh))
        page.get_by_label("Labels (optional)", exact=True).set_input_files(str(labels))
        page.get_by_label("Dataset").select_option("scannet")
        page.get_by_label("Name (optional)").fill("Test room")
        page.get_by_role("button", name="Upload").click()
        expect(error).to_be_hidden()
        bar = page.locator("#upload-progress")
        expect(bar).to_be_visible()
        # (polled from here: the page's CSP forbids the eval that wait_for_function uses)
        deadline = time.monotonic() + 20
        while not 0 < page.evaluate("document.getElementById('upload-progress').value") < 100:
            assert time.monotonic() < deadline, "the upload bar never showed a partial value"
            page.wait_for_timeout(50)
        page.screenshot(path=str(shot_dir / "upload-progress-desktop.png"))
        page.wait_for_url(f"{base}/app/scenes/*", timeout=60_000)
        cdp.send("Network.emulateNetworkConditions", {
            "offline": False, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1})
        scene_url = page.url

        # --- the scene page: 3D by category, legend, naming under the pointer ---------------
        page.wait_for_selector("body[data-ready='1']")
        expect(page.get_by_role("heading", name="Test room")).to_be_visible()
        names = {"wall": 800, "floor": 308, "sofa": 110, "chair": 104}
        for name, n in {k: v for k, v in room_categories(room).items() if k in names}.items():
            item = page.locator(".legend-item", has_text=name).first
            expect(item).to_contain_text(f"{n:,}")
        frac = _canvas_fraction(page, "#scene-canvas")
        assert frac > 0.05, f"the scene canvas drew only {frac:.1%} non-background pixels"
        box = page.locator("#scene-canvas").bounding_box()
        page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.55)
        expect(page.locator("#pick")).to_contain_text("Under the pointer:")
        picked = page.locator("#pick").inner_text().split(":", 1)[1].strip()
        assert picked in set(room_categories(room)) | {"unlabelled"}, picked
        page.mouse.click(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.55)
        expect(page.locator("#pick")).to_contain_text(f"Clicked: {picked}")
        floor = page.locator(".legend-item", has_text="floor").first
        before_highlight = page.locator("#scene-canvas").screenshot()
        floor.focus()
        page.keyboard.press("Enter")
        expect(floor).to_have_attribute("aria-pressed", "true")
        page.wait_for_timeout(100)
        assert page.locator("#scene-canvas").screenshot() != before_highlight
        page.keyboard.press("Enter")
        expect(floor).to_have_attribute("aria-pressed", "false")
        # Choices come from lasst.settings.
        assert page.get_by_label("View sampling").locator("option").all_inner_texts() == [
            "lasst (default)", "text2mesh"]
        assert page.get_by_label("Colour regulariser").input_value() == "hsv"
        _shoot(page, shot_dir, "scene")

        # --- a bad job: the service's sentence inline, the form kept -------------------------
        page.get_by_label("Category 2", exact=True).select_option("wall")
        page.get_by_label("Category 1", exact=True).select_option("wall")
        _fill_job_form(page, ["red brick", "blue paint"], 3)
        page.get_by_role("button", name="Start the job").click()
        expect(page.locator("#job-error")).to_contain_text("more than once")
        assert page.get_by_label("Prompt 2", exact=True).input_value() == "blue paint"

        # --- a 2-category job, watched to the end without a reload -----------------------------
        page.get_by_label("Category 1", exact=True).select_option("floor")
        _fill_job_form(page, ["a wooden floor", "red brick wall"], 25)
        page.get_by_role("button", name="Start the job").click()
        page.wait_for_url(f"{base}/app/jobs/*")
        job_url = page.url
        page.evaluate("window.__sameDocument = 'yes'")
        captions: list[str] = []
        values: list[float] = []
        deadline = time.monotonic() + 240
        status = page.locator("#job-status [data-role='status']")
        while time.monotonic() < deadline:
            captions.append(page.locator("#job-status [data-role='caption']").inner_text())
            values.append(page.evaluate("document.querySelector('#job-status progress').value"))
            if status.inner_text() in ("Done", "Failed", "Cancelled"):
                break
            page.wait_for_timeout(150)
        assert status.inner_text() == "Done", (status.inner_text(), captions[-3:])
        assert page.evaluate("window.__sameDocument") == "yes", "the page was reloaded"
        assert values[-1] == 100
        assert values == sorted(values), values
        running = [c for c in captions if "iteration" in c and "of 2" in c]
        assert running, f"never saw the running progress; captions: {sorted(set(captions))}"
        expect(page.locator("#job-status [data-role='cancel']")).to_be_hidden()
        # --- the result, shown in place (no reload): side by side in 3D, report, pictures,
        # downloads --------------------------------------------------------------------------
        page.wait_for_selector("body[data-ready='1']", timeout=30_000)
        assert page.evaluate("window.__sameDocument") == "yes", "the page was reloaded"
        assert page.url == job_url
        originals = page.locator("#view-original canvas").screenshot()
        results = page.locator("#view-result canvas").screenshot()
        for key, png in (("original", originals), ("result", results)):
            frac = _drawn_fraction(png)
            assert frac > 0.05, f"the {key} view drew only {frac:.1%} non-background pixels"
        assert originals != results, "the result looks exactly like the original"
        _drag(page, "#view-original canvas", 120, 20)
        page.wait_for_timeout(150)
        assert page.locator("#view-result canvas").screenshot() != results, \
            "the result view did not follow the original's camera"
        page.get_by_role("button", name="Reset view").click()
        page.wait_for_timeout(100)
        home = page.locator("#view-result canvas").screenshot()
        assert _drawn_fraction(home) == pytest.approx(_drawn_fraction(results), abs=0.01)
        page.locator("#view-original canvas").focus()  # the keyboard moves both views too
        for _ in range(4):
            page.keyboard.press("Shift+ArrowLeft")
        page.keyboard.press("-")
        page.wait_for_timeout(150)
        assert page.locator("#view-result canvas").screenshot() != home
        page.keyboard.press("Home")
        rows = page.locator("#report tbody tr")
        expect(rows).to_have_count(2)
        expect(rows.nth(0)).to_contain_text("floor")
        expect(rows.nth(1)).to_contain_text("wall")
        expect(page.get_by_role("heading", name="Report")).to_contain_text("mean CLIP score")
        for alt in ("before restyling", "after restyling"):
            img = page.get_by_alt_text(alt, exact=False)
            expect(img).to_be_visible()
            assert page.evaluate("(img) => img.naturalWidth", img.element_handle()) > 0
        for label in ("Restyled mesh (OBJ, vertex colours)", "Before (PNG)", "After (PNG)",
                      "Run report (JSON)"):
            expect(page.get_by_role("link", name=label)).to_be_visible()
        with page.expect_download() as dl:
            page.get_by_role("link", name="Restyled mesh (OBJ, vertex colours)").click()
        obj = Path(dl.value.path()).read_text()
        assert dl.value.suggested_filename.endswith("-result.obj")
        v_lines = [ln for ln in obj.splitlines() if ln.startswith("v ")]
        assert len(v_lines) == len(room.vertices)
        assert all(len(ln.split()) == 7 for ln in v_lines[:50])
        _shoot(page, shot_dir, "job")

        # --- the scenes list --------------------------------------------------------------------
        page.get_by_role("link", name="Scenes", exact=True).click()
        listed = page.locator("#scene-list tbody tr", has_text="Test room")
        expect(listed).to_have_count(1)
        for cell, text in zip(listed.first.locator("td").all(),
                              ["Test room", "scannet", f"{len(room.vertices):,}",
                               f"{len(room.faces):,}", str(len(room_categories(room)))]):
            expect(cell).to_have_text(text)
        _shoot(page, shot_dir, "scenes")

        # --- a second job, cancelled from the jobs list -----------------------------------------
        page.goto(scene_url)
        page.wait_for_selector("body[data-ready='1']")
        page.get_by_label("Category 2", exact=True).select_option("")
        _fill_job_form(page, ["green carpet"], 3000)
        page.get_by_label("Prompt 2", exact=True).fill("")
        page.get_by_role("button", name="Start the job").click()
        page.wait_for_url(f"{base}/app/jobs/*")
        second = page.url.rsplit("/", 1)[1]
        page.get_by_role("link", name="Jobs", exact=True).click()
        row = page.locator(f"tr[data-job='{second}']")
        expect(row.locator("[data-role='status']")).to_have_text("Running", timeout=120_000)
        expect(row.locator("[data-role='caption']")).to_contain_text("iteration", timeout=120_000)
        first_row = page.locator(f"tr[data-job='{job_url.rsplit('/', 1)[1]}']")
        expect(first_row.locator("[data-role='status']")).to_have_text("Done")
        expect(first_row.get_by_role("link", name="Open result")).to_be_visible()
        _shoot(page, shot_dir, "jobs")
        row.get_by_role("button", name=f"Cancel job {second[:8]}").click()
        page.wait_for_url(f"{base}/app/jobs")
        row = page.locator(f"tr[data-job='{second}']")
        expect(row.locator("[data-role='status']")).to_have_text("Cancelled", timeout=60_000)
        expect(row.get_by_role("button", name=f"Cancel job {second[:8]}")).to_be_hidden()
        api = webapp_service.client.get(f"/jobs/{second}").json()
        assert api["status"] == "cancelled" and api["cancel_requested"]

        # --- sign out: the pages are closed again -------------------------------------------
        page.get_by_role("button", name="Sign out").click()
        page.wait_for_url(f"{base}/app/login")
        page.goto(job_url)
        assert page.url.startswith(f"{base}/app/login")
    scene_id = scene_url.rsplit("/", 1)[1]
    assert refused == [(401, "/app/login"), (422, "/app/scenes"),
                       (422, f"/app/scenes/{scene_id}/jobs")], refused
    for name in ("login", "scenes", "scene", "job", "jobs"):
        for size in SIZES:
            assert (shot_dir / f"{name}-{size}.png").stat().st_size > 10_000


def room_categories(room) -> dict[str, int]:
    from lasst.categories import category_name

    return {category_name(k): v for k, v in room.categories().items() if k != 0}
