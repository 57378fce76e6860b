"""A textured scan's job page in Chromium against the real service, worker and a tiny CLIP: the
result view can show the styled texture (``GET /jobs/{id}/texture.glb``) through the service's
one viewer, and what it draws carries the texture's one-texel checker, detail no vertex colour
of the coarse mesh can hold; the highlight and Before fall back to the vertex-coloured result and
the page says so."""
from __future__ import annotations

import io

import numpy as np
import pytest

from lasst_server_testlib import FAST_OPTIONS
from test_job_page_browser import _sign_in
from test_study_browser import _drawn_fraction, _need_browser
from test_webapp_browser import _shoot, chromium_page, shot_dir  # noqa: F401 - a fixture

pytestmark = pytest.mark.browser

BACKGROUND = np.array([0xe8, 0xe8, 0xe8])


def _detail(png: bytes) -> tuple[float, float]:
    """Mean absolute Laplacian of the grey levels over the drawn pixels away from any
    background (so the room's outline does not count), and the drawn fraction."""
    from PIL import Image
    from scipy import ndimage

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.float64)
    drawn = np.abs(img - BACKGROUND).sum(axis=2) > 24
    inner = ndimage.binary_erosion(drawn, iterations=3)
    lap = np.abs(ndimage.laplace(img.mean(axis=2)))
    return float(lap[inner].mean()) if inner.any() else 0.0, float(drawn.mean())


def test_a_textured_job_shows_its_styled_texture(webapp_service, tmp_path, shot_dir):
    _need_browser()
    from playwright.sync_api import expect

    from lasst.testing.synthetic_scans import write_scan_glb
    from lasst.testing.synthetic_textures import detailed_scan_room

    s = webapp_service
    room = detailed_scan_room(seed=6, scale=1)
    glb = write_scan_glb(room, tmp_path / "scan.glb")
    labels = tmp_path / "labels.txt"
    np.savetxt(labels, room.labels, fmt="%d")
    r = s.upload_scene(glb, labels, dataset="other", same_bytes=True)
    assert r.status_code in (200, 201), r.text
    r = s.client.post("/jobs", json={"scene_id": r.json()["id"],
                                     "prompts": {"floor": "a red floor"},
                                     "iterations": 2, "seed": 1, "options": dict(FAST_OPTIONS)})
    assert r.status_code == 202, r.text
    job = s.wait_status(r.json()["id"], ("succeeded",), timeout=300)
    with chromium_page() as (context, page):
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        _sign_in(page, s.base_url)
        page.goto(f"{s.base_url}/app/jobs/{job['id']}")
        page.wait_for_selector("body[data-ready='1']")
        result = page.locator("#view-result canvas")
        result.focus()
        for _ in range(3):  # closer: a texel spans several pixels
            page.keyboard.press("+")
        page.wait_for_timeout(300)
        vertex = result.screenshot()

        page.get_by_label("Show the styled texture").click()
        for _ in range(300):
            if page.locator("body").get_attribute("data-texture") == "shown" or errors:
                break
            page.wait_for_timeout(100)
        assert not errors, errors
        assert page.locator("body").get_attribute("data-texture") == "shown", (
            page.locator("#texture-status").inner_text())
        assert page.evaluate("window.appTexture.view.textured") is True
        expect(page.locator("#view-result")).to_be_hidden()
        page.wait_for_timeout(300)
        textured = page.locator("#view-texture canvas").screenshot()
        (shot_dir / "job-result-vertex-colours.png").write_bytes(vertex)
        (shot_dir / "job-result-styled-texture.png").write_bytes(textured)
        _shoot(page, shot_dir, "job-styled-texture")
        vertex_detail, vertex_drawn = _detail(vertex)
        texture_detail, texture_drawn = _detail(textured)
        print(f"mean |Laplacian| over the drawn room: vertex colours {vertex_detail:.2f}, "
              f"styled texture {texture_detail:.2f} (drawn {vertex_drawn:.2f}, {texture_drawn:.2f})")
        # the same room from the same place (the views move together)
        poses = page.evaluate("[window.appViewer.views[1], window.appTexture.view].map("
                              "v => v.camera.position.toArray())")
        assert np.allclose(poses[0], poses[1], atol=1e-6), poses
        assert vertex_drawn > 0.3 and texture_drawn > 0.3 and _drawn_fraction(textured) > 0.3
        assert texture_detail > 3 * vertex_detail and texture_detail > 2.0, (
            vertex_detail, texture_detail)

        # the highlight and Before are vertex colours: the vertex-coloured result comes back
        page.get_by_label("Highlight the restyled categories", exact=False).check()
        page.wait_for_selector("body[data-texture='hidden']", state="attached")
        expect(page.locator("#view-result")).to_be_visible()
        expect(page.locator("#texture-status")).to_contain_text("vertex-coloured result")
        page.get_by_label("Highlight the restyled categories", exact=False).uncheck()
        page.wait_for_selector("body[data-texture='shown']", state="attached")
        page.get_by_label("Before", exact=True).check()
        page.wait_for_selector("body[data-texture='hidden']", state="attached")
        expect(page.locator("#texture-status")).to_contain_text("colours per vertex")
