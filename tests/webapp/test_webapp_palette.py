"""The category colours of the scene page's legend and 3D view (``lasst.categories``): no two
categories that scans commonly hold look alike (cabinet, refrigerator and bag were three similar
magentas), measured as CIEDE2000 distances in CIELAB; none is near the viewers' background or
greys; every category of the real scan scene0470_00 differs from every other."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from lasst.categories import CATEGORY_COLORS, NYU40, category_color, resolve_category
from server.webapp import presenters

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"
# ScanNet's twenty benchmark classes, and the small objects scans hold most often besides.
COMMON = ["wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window",
          "bookshelf", "picture", "counter", "desk", "curtain", "refrigerator", "shower curtain",
          "toilet", "sink", "bathtub", "other furniture", "bag", "other prop",
          "other structure", "box", "pillow", "lamp", "television", "shelves", "whiteboard"]
VIEW_GREYS = ["#e8e8e8", "#bebebe", "#ffffff"]  # background, faded entries, the page


def srgb_to_lab(rgb) -> np.ndarray:
    """sRGB in 0..1, shape (n, 3), to CIELAB under D65."""
    rgb = np.asarray(rgb, float)
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124564, 0.3575761, 0.1804375],
                  [0.2126729, 0.7151522, 0.0721750],
                  [0.0193339, 0.1191920, 0.9503041]])
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]),
                     200 * (f[:, 1] - f[:, 2])], 1)


def ciede2000(lab1, lab2) -> np.ndarray:
    """CIEDE2000 colour difference (Sharma, Wu and Dalal 2005), element-wise over (..., 3)."""
    L1, a1, b1 = np.moveaxis(np.asarray(lab1, float), -1, 0)
    L2, a2, b2 = np.moveaxis(np.asarray(lab2, float), -1, 0)
    cm = (np.hypot(a1, b1) + np.hypot(a2, b2)) / 2
    g = 0.5 * (1 - np.sqrt(cm ** 7 / (cm ** 7 + 25.0 ** 7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.degrees(np.arctan2(b1, a1p)) % 360
    h2p = np.degrees(np.arctan2(b2, a2p)) % 360
    dh = h2p - h1p
    dh = np.where(c1p * c2p == 0, 0,
                  np.where(dh > 180, dh - 360, np.where(dh < -180, dh + 360, dh)))
    d_hue = 2 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh) / 2)
    lpm, cpm, hsum = (L1 + L2) / 2, (c1p + c2p) / 2, h1p + h2p
    hpm = np.where(c1p * c2p == 0, hsum,
                   np.where(np.abs(h1p - h2p) <= 180, hsum / 2,
                            np.where(hsum < 360, (hsum + 360) / 2, (hsum - 360) / 2)))
    t = (1 - 0.17 * np.cos(np.radians(hpm - 30)) + 0.24 * np.cos(np.radians(2 * hpm))
         + 0.32 * np.cos(np.radians(3 * hpm + 6)) - 0.20 * np.cos(np.radians(4 * hpm - 63)))
    rc = 2 * np.sqrt(cpm ** 7 / (cpm ** 7 + 25.0 ** 7))
    rt = -np.sin(np.radians(60 * np.exp(-(((hpm - 275) / 25) ** 2)))) * rc
    sl = 1 + 0.015 * (lpm - 50) ** 2 / np.sqrt(20 + (lpm - 50) ** 2)
    sc, sh = 1 + 0.045 * cpm, 1 + 0.015 * cpm * t
    return np.sqrt(((L2 - L1) / sl) ** 2 + ((c2p - c1p) / sc) ** 2 + (d_hue / sh) ** 2
                   + rt * ((c2p - c1p) / sc) * (d_hue / sh))


def lab_of(hex_colour: str) -> np.ndarray:
    h = hex_colour.lstrip("#")
    return srgb_to_lab(np.array([[int(h[i:i + 2], 16) / 255 for i in (0, 2, 4)]]))[0]


def delta(c1: str, c2: str) -> float:
    return float(ciede2000(lab_of(c1), lab_of(c2)))


def closest_pair(ids) -> tuple[float, str, str]:
    return min((delta(category_color(a), category_color(b)), NYU40[a].name, NYU40[b].name)
               for a, b in itertools.combinations(ids, 2))


def test_ciede2000_matches_the_published_pairs():
    # Pairs and differences from Sharma, Wu and Dalal's test data.
    for a, b, expected in [((50, 2.6772, -79.7751), (50, 0, -82.7485), 2.0425),
                           ((50, -1.3802, -84.2814), (50, 0, -82.7485), 1.0),
                           ((60.2574, -34.0099, 36.2677), (60.4626, -34.1751, 39.4387), 1.2644),
                           ((22.7233, 20.0904, -46.694), (23.0331, 14.973, -42.5619), 2.0373),
                           ((50, 2.5, 0), (73, 25, -18), 27.1492)]:
        assert float(ciede2000(np.array(a), np.array(b))) == pytest.approx(expected, abs=1e-3)


def test_cabinet_refrigerator_and_bag_are_clearly_different():
    ids = [resolve_category(n).id for n in ("cabinet", "refrigerator", "bag")]
    d, a, b = closest_pair(ids)
    assert d >= 20, f"{a} and {b} look alike: CIEDE2000 {d:.1f}"


def test_commonly_present_categories_have_no_near_duplicate():
    ids = [resolve_category(n).id for n in COMMON]
    d, a, b = closest_pair(ids)
    assert d >= 15, f"{a} and {b} look alike: CIEDE2000 {d:.1f}"
    d, a, b = closest_pair(range(1, 41))
    assert d >= 12, f"{a} and {b} look alike: CIEDE2000 {d:.1f}"


def test_no_category_looks_like_the_view_background_or_the_unlabelled_grey():
    assert category_color(0) == "#9a9a9a"  # UNLABELLED in static/viewer.js
    for cid in range(1, 41):
        for grey in VIEW_GREYS + [category_color(0)]:
            d = delta(category_color(cid), grey)
            assert d >= 12, f"{NYU40[cid].name} is close to the grey {grey}: CIEDE2000 {d:.1f}"


def test_the_web_app_uses_the_palette_and_bad_ids_are_refused():
    assert [presenters.category_color(i) for i in range(41)] == list(CATEGORY_COLORS)
    rows = presenters.legend([{"id": 24, "name": "refrigerator", "vertices": 10}])
    assert rows[0]["color"] == category_color(24)
    for bad in (-1, 41, True):
        with pytest.raises(ValueError, match="category id must be in 0..40"):
            category_color(bad)


def test_every_category_of_the_real_scan_has_its_own_colour():
    scan = SCANS / "scene0470_00"
    if not scan.is_dir():
        pytest.skip(f"the real ScanNet scans are not at {SCANS} (they live in ../shared/scans "
                    "beside the repository)")
    from lasst.scene import load_scene

    scene = load_scene(scan / "scene0470_00_vh_clean_2.ply",
                       labels=scan / "scene0470_00_vh_clean_2.labels.ply")
    present = sorted(scene.categories())
    assert len(present) >= 8
    d, a, b = closest_pair(present)
    assert d >= 15, f"{a} and {b} of scene0470_00 look alike: CIEDE2000 {d:.1f}"
