"""The released behaviour on a real ScanNet room (scene0470_00): categories independent of
each other, and every kept view's pixel fraction as the released renderer and mask define it,
recomputed here by a separate, plain projection of the triangles."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from lasst.outputs import write_outputs
from lasst.pipeline import stylize
from lasst.scene import load_scene
from lasst.settings import StylizeSettings

SCAN = Path(__file__).resolve().parents[2] / ".." / "shared" / "scans" / "scene0470_00"
PLY = SCAN / "scene0470_00_vh_clean_2.ply"

pytestmark = pytest.mark.skipif(not PLY.is_file(),
                                reason=f"the real ScanNet scan is not at {SCAN}")

# few, small iterations: the check is on which colours and views come out, not their quality
FAST = dict(iterations=2, image_size=48, score_views=1, fourier_features=16, mlp_width=32,
            search_image_size=32,
            seed=12, forbidden=())
DOOR, FLOOR = 8, 2


@pytest.fixture(scope="module")
def scan():
    return load_scene(str(PLY))


@pytest.fixture(scope="module")
def floor_and_door(scan, tiny_clip, tmp_path_factory):
    """The result of styling floor and door together, and the directory its outputs went to."""
    result = stylize(scan, {"floor": "wooden floor", "door": "red door"},
                     StylizeSettings(**FAST), tiny_clip)
    out = tmp_path_factory.mktemp("scan")
    write_outputs(result, out)
    return result, out


def test_door_colours_do_not_depend_on_the_floor_being_styled(scan, tiny_clip, floor_and_door):
    together, _ = floor_and_door
    alone = stylize(scan, {"door": "red door"}, StylizeSettings(**FAST), tiny_clip)
    door, floor = scan.labels == DOOR, scan.labels == FLOOR
    assert np.array_equal(together.colors[door], alone.colors[door])
    assert together.categories[1].views == alone.categories[0].views
    # the test can fail: both categories were styled (one Adam step: the last forward pass
    # of two iterations), nothing else changed
    assert np.abs(together.colors[door] - scan.colors[door]).max() > 1e-4
    assert np.abs(together.colors[floor] - scan.colors[floor]).max() > 1e-4
    untouched = ~(door | floor)
    assert np.array_equal(together.colors[untouched], scan.colors[untouched])


# --- an independent measure of the pixel fraction --------------------------------------------

def _unit(vertices):
    centre = vertices.mean(axis=0)
    return (vertices - centre) / np.linalg.norm(vertices - centre, axis=1).max()


def _camera(elevation, azimuth):
    """Eye on the unit sphere (elevation from +z), looking at the centre, up (-zx, -zy,
    x^2+y^2); rows: right, up, back (a right-handed camera frame looking along -z, as
    Kaolin's)."""
    eye = np.array([math.sin(elevation) * math.cos(azimuth),
                    math.sin(elevation) * math.sin(azimuth), math.cos(elevation)])
    up = np.array([-eye[2] * eye[0], -eye[2] * eye[1], eye[0] ** 2 + eye[1] ** 2])
    if np.linalg.norm(up) < 1e-9:
        up = np.array([0.0, 1.0, 0.0])
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    return eye, np.stack([right, np.cross(right, forward), -forward])


def kaolin_fraction(vertices, faces, labels, category, elevation, azimuth, fov, size):
    """Fraction of a size x size image covered by the category rendered alone, by the rules of
    the released code written out plainly: a face belongs to the category when all three of its
    vertices carry the label; a face is drawn when its normal's z in camera coordinates (the
    camera looking along -z) is positive; a pixel is covered when its centre lies inside a
    drawn face's projection. Faces reaching behind the camera are tested per pixel by a
    ray-triangle intersection instead."""
    tri = vertices[faces[(labels[faces] == category).all(axis=1)]]          # (k, 3, 3)
    eye, rot = _camera(elevation, azimuth)
    cam = (tri - eye) @ rot.T                                           # camera coordinates
    normal = np.cross(cam[:, 1] - cam[:, 0], cam[:, 2] - cam[:, 0])
    cam = cam[normal[:, 2] > 0]                                         # Kaolin's face test
    cam[:, :, 2] *= -1                                                  # depth ahead, > 0
    half = math.tan(fov / 2)
    centres = ((np.arange(size) + 0.5) / size * 2 - 1) * half
    covered = np.zeros((size, size), dtype=bool)                             # [row, col]
    ahead = (cam[:, :, 2] > 1e-6).all(axis=1)
    # in front of the camera: 2D point-in-triangle over each face's bounding box of pixels
    proj = cam[ahead][:, :, :2] / cam[ahead][:, :, 2:3]                      # x right, y up
    to_col = lambda x: (x / half + 1) / 2 * size - 0.5                      # noqa: E731
    to_row = lambda y: (-y / half + 1) / 2 * size - 0.5                     # noqa: E731
    col, row = to_col(proj[..., 0]), to_row(proj[..., 1])                  # (k, 3) each
    c_lo = np.maximum(0, np.ceil(col.min(1))).astype(int)
    c_hi = np.minimum(size - 1, np.floor(col.max(1))).astype(int)
    r_lo = np.maximum(0, np.ceil(row.min(1))).astype(int)
    r_hi = np.minimum(size - 1, np.floor(row.max(1))).astype(int)
    some = (c_lo <= c_hi) & (r_lo <= r_hi)          # faces whose box holds a pixel centre
    proj, c_lo, c_hi, r_lo, r_hi = proj[some], c_lo[some], c_hi[some], r_lo[some], r_hi[some]
    span = max(int((c_hi - c_lo).max(initial=0)), int((r_hi - r_lo).max(initial=0))) + 1
    for dr in range(span):          # every (face, pixel of its box) pair, one offset at a time
        for dc in range(span):
            r, c = r_lo + dr, c_lo + dc
            ok = (r <= r_hi) & (c <= c_hi)
            if not ok.any():
                continue
            p, r, c = proj[ok], r[ok], c[ok]
            px, py = centres[c], -centres[r]
            (x0, y0), (x1, y1), (x2, y2) = p[:, 0].T, p[:, 1].T, p[:, 2].T
            e0 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
            e1 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
            e2 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
            inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
            covered[r[inside], c[inside]] = True
    # reaching behind the camera: Moeller-Trumbore against every pixel's ray (t > 0)
    px, py = np.meshgrid(centres, -centres)
    rays = np.stack([px, py, np.ones_like(px)], axis=-1).reshape(-1, 3)
    for a, b, c in cam[~ahead]:
        e1, e2 = b - a, c - a
        p = np.cross(rays, e2)
        det = p @ e1
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
        s = -a
        u = (p @ s) * inv
        q = np.cross(s, e1)
        v = (rays @ q) * inv
        t = (q @ e2) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        covered |= hit.reshape(size, size)
    return covered.mean()


def test_kept_views_fractions_match_an_independent_measure_and_lie_in_bounds(
        scan, floor_and_door):
    report = json.loads((floor_and_door[1] / "report.json").read_text())
    size = report["settings"]["search_image_size"]
    unit = _unit(scan.vertices)
    for cat in report["categories"]:
        # the bounds in force: the configured (0.25, 0.70), wider by 0.01 per side for each
        # attempt whose 1000 candidates all failed
        lo, hi = cat["ratio_bounds"]
        assert lo <= 0.25 and hi >= 0.7 and round(0.25 - lo + hi - 0.7, 6) <= 0.1, cat
        assert cat["views_found"] == len(cat["views"]) >= 5
        label = {"floor": FLOOR, "door": DOOR}[cat["name"]]
        for view in cat["views"]:
            assert lo < view["ratio"] < hi
            mine = kaolin_fraction(unit, scan.faces, scan.labels, label, view["elevation"],
                                   view["azimuth"], view["fov"], size)
            assert abs(mine - view["ratio"]) <= 0.01, (cat["name"], view, mine)
            assert lo < mine < hi, (cat["name"], view, mine)
