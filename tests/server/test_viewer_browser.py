"""The viewer module (``static/viewer.js``) in headless Chromium, loading GLBs from the JSON API
with the bearer token: a scene coloured by category from its ``_LABEL`` attribute, and a job's
original and result side by side, moving together (what the web app's scene and job pages do).

The service is the real one (uvicorn on PostgreSQL + Redis, a Celery worker). The page is a
small HTML document answered by Playwright at a path of the service's own origin, so the module
and three.js come from the service as the study's pages load them (``/study/static``,
``/study/vendor/three``).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "study_app"))

from test_study_browser import CHROMIUM, CHROMIUM_ARGS, _drag, _drawn_fraction, _need_browser  # noqa: E402

pytestmark = pytest.mark.browser

PAGE = """<!doctype html><html><head><meta charset="utf-8">
<script type="importmap">{"imports": {"three": "/study/vendor/three/build/three.module.js",
 "three/addons/": "/study/vendor/three/jsm/"}}</script>
<style>canvas { width: 480px; height: 360px; display: block; }</style></head><body>
<canvas id="a"></canvas><canvas id="b"></canvas>
<script type="module">
import * as viewer from '/study/static/viewer.js';
window.viewer = viewer;
document.body.dataset.ready = '1';
</script></body></html>"""


def _open(page, base: str):
    page.route(f"{base}/viewer-test", lambda route: route.fulfill(
        status=200, content_type="text/html", body=PAGE))
    page.goto(f"{base}/viewer-test")
    page.wait_for_selector("body[data-ready='1']")


def _colour_share(png: bytes, rgb: tuple[int, int, int], tol: int = 40) -> float:
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return float((np.abs(img - np.array(rgb)).max(axis=2) < tol).mean())


@pytest.fixture()
def browser_page():
    _need_browser()
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 800})
            page.set_default_timeout(60_000)
            page.on("pageerror", lambda e: errors.append(str(e)))
            yield page
        finally:
            browser.close()
    assert not errors, errors


def test_viewer_colours_a_scene_by_category_from_the_api(pg_service, scannet_pair, browser_page):
    mesh, labels = scannet_pair
    scene = pg_service.upload_scene(mesh, labels).json()
    page = browser_page
    _open(page, pg_service.base_url)
    auth = {"headers": {"Authorization": f"Bearer {pg_service.token}"}}
    got = page.evaluate("""async ([url, fetchOptions]) => {
        const v = await viewer.createViewer(document.getElementById('a'), { url, fetchOptions });
        window.v = v;
        const counts = {};
        for (const id of v.labels) counts[id] = (counts[id] || 0) + 1;
        const size = v.box.getSize(new v.box.min.constructor());
        return { n: v.labels.length, counts, size: [size.x, size.y, size.z] };
    }""", [f"/scenes/{scene['id']}/mesh.glb", auth])
    assert got["n"] == scene["num_vertices"]
    expected = {str(c["id"]): c["vertices"] for c in scene["categories"]}
    assert {k: v for k, v in got["counts"].items() if k != "0"} == expected
    # Upright: the room's height (z in the file) is three.js's y.
    from lasst.scene import load_scene

    source = load_scene(mesh, labels=labels)
    extent = np.ptp(source.vertices, axis=0)
    assert np.allclose(got["size"], [extent[0], extent[2], extent[1]], atol=1e-3)

    canvas = page.locator("#a")
    scan = canvas.screenshot()
    assert _drawn_fraction(scan) > 0.05
    # Floor red, every other category blue: both are on screen; highlighting the floor fades
    # the blue away while the red stays.
    palette = {str(c["id"]): "#ff0000" if c["id"] == 2 else "#0000ff" for c in scene["categories"]}
    page.evaluate("(p) => v.setColors(viewer.categoryColors(v.labels, p))", palette)
    by_category = canvas.screenshot()
    red, blue = _colour_share(by_category, (200, 0, 0), 60), _colour_share(by_category, (0, 0, 200), 60)
    assert red > 0.01 and blue > 0.01, (red, blue)
    page.evaluate("(p) => v.setColors(viewer.categoryColors(v.labels, p, { highlight: 2 }))", palette)
    faded = canvas.screenshot()
    assert _colour_share(faded, (0, 0, 200), 60) < blue / 5
    assert _colour_share(faded, (200, 0, 0), 60) > red / 2
    page.evaluate("() => v.setColors(null)")
    assert canvas.screenshot() == scan                    # the scan's own colours are back

    # The label under the pointer: the centre of the start view looks at the room's inside.
    box = canvas.bounding_box()
    under = page.evaluate("([x, y]) => v.labelAt(x, y)",
                          [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2])
    assert under is not None and str(int(under)) in {**expected, "0": 0}
    assert page.evaluate("() => v.labelAt(1, 1)") is None   # the page's corner: no room there

    # Orbit, then Home on the focused canvas brings the start view back.
    _drag(page, "#a", 120, 40)
    assert canvas.screenshot() != scan
    canvas.focus()
    page.keyboard.press("Home")
    assert _drawn_fraction(canvas.screenshot()) == pytest.approx(_drawn_fraction(scan), abs=0.01)

    # A refused request rejects with the service's sentence.
    message = page.evaluate("""async (url) => {
        try { await viewer.createViewer(document.getElementById('b'), { url }); return null; }
        catch (err) { return err.message; } }""", f"/scenes/{scene['id']}/mesh.glb")
    assert message and "token" in message.lower(), message


def test_original_and_result_move_together(pg_service, worker_factory, scannet_pair, browser_page):
    mesh, labels = scannet_pair
    scene = pg_service.upload_scene(mesh, labels).json()
    worker_factory()
    r = pg_service.post_job(scene["id"], {"floor": "a wooden floor", "wall": "red brick"},
                            iterations=3)
    job = pg_service.wait_status(r.json()["id"], ("succeeded",), timeout=240)
    page = browser_page
    _open(page, pg_service.base_url)
    auth = {"headers": {"Authorization": f"Bearer {pg_service.token}"}}
    same = page.evaluate("""async ([a, b, fetchOptions]) => {
        const views = await Promise.all([
            viewer.createViewer(document.getElementById('a'), { url: a, fetchOptions }),
            viewer.createViewer(document.getElementById('b'), { url: b, fetchOptions })]);
        window.sync = true;
        window.group = viewer.linkViews(views, { enabled: () => window.sync });
        window.views = views;
        return views[0].box.equals(views[1].box) && views[1].labels !== null;
    }""", [f"/scenes/{scene['id']}/mesh.glb", f"/jobs/{job['id']}/result.glb", auth])
    assert same
    a, b = page.locator("#a"), page.locator("#b")
    before = (a.screenshot(), b.screenshot())
    assert before[0] != before[1]                         # the result's colours, not the scan's
    _drag(page, "#a", 100, 30)
    moved = (a.screenshot(), b.screenshot())
    assert moved[0] != before[0] and moved[1] != before[1]
    poses = page.evaluate("() => views.map((v) => v.camera.position.toArray())")
    assert np.allclose(poses[0], poses[1])
    page.evaluate("() => { window.sync = false; }")
    _drag(page, "#a", -80, 0)
    assert b.screenshot() == moved[1] and a.screenshot() != moved[0]
    page.evaluate("() => group.home()")
    assert (a.screenshot(), b.screenshot()) == before
    # The result's colours are the job's scene.obj, not the scan's.
    from lasst.scene import read_obj_colors

    colours = read_obj_colors(pg_service.data_dir / "results" / job["id"] / "scene.obj")
    shown = np.array(page.evaluate("() => Array.from(views[1].originalColors().slice(0, 30))"))
    from lasst.scene.textured import srgb_to_linear

    assert np.abs(shown - srgb_to_linear(np.clip(colours[:10], 0, 1)).ravel()).max() < 1e-4
