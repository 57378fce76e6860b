"""Textured scans through the web app's upload form, in headless Chromium on the real service:
a textured OBJ as three files (the mesh, and its .mtl and image chosen together in the second
field), the same kind of scan as one zip, and a GLB. Each reaches its scene page, which shows the
room in its texture's colours ("scan colours") and, since its labels were predicted during the
upload, says so without a sentence saying the scan has no labels. The form's fields name every
format they take."""
from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest

from lasst_server_testlib import TOKEN
from test_study_browser import (BACKGROUND, CHROMIUM, CHROMIUM_ARGS,  # noqa: F401
                                _drawn_fraction, _need_browser)
from test_webapp_browser import _shoot, chromium_page, shot_dir  # noqa: F401

pytestmark = pytest.mark.browser

MESH_LABEL = "Mesh (PLY, OBJ, GLB or glTF), or a ZIP of it with its files"
SIDE_LABEL = "Files the mesh names (optional)"


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """Two synthetic textured scans as OBJ + MTL + PNG (another seed each, so each upload is a
    scene of its own), and a GLB; without a ceiling, so the default camera sees the floor."""
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb, write_scan_obj

    out = {}
    for seed in (11, 12):
        d = tmp_path_factory.mktemp(f"scan{seed}")
        obj = write_scan_obj(make_scan_room(seed=seed, step=0.5, ceiling=False), d / "kitchen.obj")
        out[seed] = (obj, obj.with_suffix(".mtl"), obj.with_suffix(".png"))
    d = tmp_path_factory.mktemp("glb")
    out["glb"] = write_scan_glb(make_scan_room(seed=13, step=0.5, ceiling=False), d / "room.glb")
    return out


def _sign_in(page, base: str) -> None:
    page.goto(f"{base}/app/login")
    page.get_by_label("API token").fill(TOKEN)
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_url(f"{base}/app/scenes")


def _brown_fraction(png: bytes) -> float:
    """Of the drawn pixels, those clearly warmer than grey (the texture's floor, sofa and
    tables; a quarter of the view from the default camera): a room drawn without its texture
    is grey, R = G = B."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    drawn = np.abs(img - np.array(BACKGROUND)).sum(axis=2) > 24
    warm = (img[..., 0] - img[..., 2]) > 25
    return float((warm & drawn).sum() / max(drawn.sum(), 1))


def _check_scene_page(page, name: str) -> None:
    from playwright.sync_api import expect

    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
    expect(page.get_by_role("heading", level=1)).to_have_text(name)
    expect(page.locator("#labels-predicted")).to_contain_text("These labels were predicted")
    warnings = page.locator(".warning").all_inner_texts()
    assert not [w for w in warnings if "no semantic labels" in w or "unlabelled" in w], warnings
    for name in ("floor", "wall"):
        expect(page.locator(".legend-item", has_text=name).first).to_be_visible()
    page.get_by_label("scan colours", exact=True).check()
    page.wait_for_timeout(200)
    scan = page.locator("#scene-canvas").screenshot()
    assert _drawn_fraction(scan) > 0.05
    assert _brown_fraction(scan) > 0.1, "the room is not drawn in its texture's colours"


def test_textured_scans_upload_from_the_form(webapp_service, scans, shot_dir):
    _need_browser()
    from playwright.sync_api import expect

    base = webapp_service.base_url
    with chromium_page() as (context, page):
        _sign_in(page, base)
        mesh_input, side_input = page.get_by_label(MESH_LABEL), page.get_by_label(SIDE_LABEL)
        for ext in (".ply", ".obj", ".glb", ".gltf", ".zip"):
            assert ext in mesh_input.get_attribute("accept")
        for ext in (".mtl", ".png", ".jpg", ".bin"):
            assert ext in side_input.get_attribute("accept")
        assert side_input.get_attribute("multiple") is not None
        expect(page.locator("#mesh-help")).to_contain_text(".zip")

        # --- a textured OBJ as three files: the mesh, its material and its image --------------
        obj, mtl, png = scans[11]
        mesh_input.set_input_files(str(obj))
        side_input.set_input_files([str(mtl), str(png)])
        page.get_by_label("Name (optional)").fill("Kitchen, three files")
        page.get_by_role("button", name="Upload").click()
        page.wait_for_url(f"{base}/app/scenes/*", timeout=60_000)
        three_id = page.url.rsplit("/", 1)[1]
        _check_scene_page(page, "Kitchen, three files")
        _shoot(page, shot_dir, "upload-three-files-scene")

        # --- the OBJ without its files: the form says what to send, inline ----------------------
        page.goto(f"{base}/app/scenes")
        page.get_by_label(MESH_LABEL).set_input_files(str(obj))
        page.get_by_role("button", name="Upload").click()
        error = page.locator("#upload-error")
        expect(error).to_be_visible(timeout=60_000)
        expect(error).to_contain_text("kitchen.obj names the material file kitchen.mtl, which "
                                      "is missing beside it")
        expect(error).to_contain_text("send the files the mesh names with it")

        # --- another scan as one zip (in a folder, as apps export it) --------------------------
        obj2, mtl2, png2 = scans[12]
        archive = obj2.parent / "kitchen-export.zip"
        with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as z:
            for f in (obj2, mtl2, png2):
                z.write(f, f"kitchen-export/{f.name}")
        page.goto(f"{base}/app/scenes")
        page.get_by_label(MESH_LABEL).set_input_files(str(archive))
        page.get_by_role("button", name="Upload").click()
        page.wait_for_url(f"{base}/app/scenes/*", timeout=60_000)
        zip_id = page.url.rsplit("/", 1)[1]
        assert zip_id != three_id
        _check_scene_page(page, "kitchen.obj")  # named after the zip's mesh

        # --- a GLB, labels predicted: no sentence above them that says it has none --------------
        page.goto(f"{base}/app/scenes")
        page.get_by_label(MESH_LABEL).set_input_files(str(scans["glb"]))
        page.get_by_role("button", name="Upload").click()
        page.wait_for_url(f"{base}/app/scenes/*", timeout=60_000)
        _check_scene_page(page, "room.glb")

        for scene_id in (three_id, zip_id):
            scene = webapp_service.client.get(f"/scenes/{scene_id}").json()
            assert scene["has_colors"] is True, scene
