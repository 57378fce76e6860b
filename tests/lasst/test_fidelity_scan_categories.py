"""Categories of one run on a real ScanNet room (scene0470_00): a category with too few views
is skipped and named (the released code's FAIL and carry on), and the search bounds of one
category do not leak into the next unless search_bounds="carry_over", which reproduces the
released in-place widening, checked against a line-by-line transcription of its loop."""

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lasst.pipeline import stylize
from lasst.render import INVALID_ID, RenderContext, category_faces
from lasst.scene import load_scene, read_obj
from lasst.session import normalize_vertices, seeded
from lasst.settings import StylizeSettings
from lasst.views import CategoryNotVisibleError, lasst_cameras

SCAN = Path(__file__).resolve().parents[2] / ".." / "shared" / "scans" / "scene0470_00"
PLY = SCAN / "scene0470_00_vh_clean_2.ply"

pytestmark = pytest.mark.skipif(not PLY.is_file(),
                                reason=f"the real ScanNet scan is not at {SCAN}")

FAST = dict(iterations=2, image_size=48, score_views=1, fourier_features=16, mlp_width=32,
            search_image_size=32, seed=12, forbidden=())
FLOOR, BAG = 2, 37


@pytest.fixture(scope="module")
def scan():
    return load_scene(str(PLY))


# --- too few views: skip that category, style the rest ----------------------------------------

@pytest.fixture(scope="module")
def floor_and_bag_cli(tiny_clip_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("skip") / "out"
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in FAST.items() if k != "forbidden"]
    proc = subprocess.run(
        [sys.executable, "-m", "lasst", "stylize", str(PLY), "--prompt", "floor=wooden floor",
         "--prompt", "bag=red leather bag", "--clip", str(tiny_clip_dir), "--forbidden", "",
         "--min-views", "90", *flags, "-o", str(out)],
        capture_output=True, text=True, timeout=600)
    return proc, out


def test_a_category_with_too_few_views_is_skipped_and_named(scan, floor_and_bag_cli):
    proc, out = floor_and_bag_cli
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "report.json").read_text())
    assert [c["name"] for c in report["categories"]] == ["floor"]
    [bag] = report["skipped"]
    assert bag["name"] == "bag" and bag["id"] == BAG and bag["min_views"] == 90
    assert 5 <= bag["views_found"] < 90
    lo, hi = bag["ratio_bounds"]
    assert lo < 0.25 and hi > 0.70                      # the search widened before giving up
    assert bag["search_attempts"] == 100 and bag["view_candidates"] > 10000
    assert "only" in bag["reason"] and "need 90" in bag["reason"]
    # stderr names it with its views and bounds
    assert (f"bag not styled ({bag['views_found']} views found, bounds {lo:.2f}-{hi:.2f})"
            in proc.stderr), proc.stderr
    # the floor is styled, the bag and everything else keep their input colours
    _, _, colors = read_obj(out / "scene.obj")
    floor, bag_v = scan.labels == FLOOR, scan.labels == BAG
    assert np.abs(colors[floor] - scan.colors[floor]).min() > 1e-4   # one step of Adam
    np.testing.assert_allclose(colors[~floor], scan.colors[~floor], atol=1e-6, rtol=0)
    assert bag_v.sum() == 251


def test_too_few_views_fail_and_all_skipped_stop_the_run(scan, tiny_clip):
    prompts = {"floor": "wooden floor", "bag": "red leather bag"}
    with pytest.raises(CategoryNotVisibleError, match="category 'bag': only"):
        stylize(scan, prompts, StylizeSettings(**FAST, min_views=90, too_few_views="fail"),
                tiny_clip)
    with pytest.raises(CategoryNotVisibleError, match="no category can be styled"):
        stylize(scan, {"bag": "red leather bag"}, StylizeSettings(**FAST, min_views=90),
                tiny_clip)


# --- search bounds across categories ------------------------------------------------------------

# an attempt of 100 candidates fails often for the bag: after 25 failed attempts the released
# lower bound, 0.25 lowered by 0.01 at a time in floating point, is just below 0
SEARCH = dict(FAST, search_candidates=100)


def released_views(fraction, rng, args, batch):
    """The released search loop, transcribed: 100 attempts, each drawing candidates one by one
    (here from batches drawn as lasst draws them) until one lies strictly inside
    (args.view_min, args.view_max); an attempt whose 100 candidates all fail widens the bounds
    in place, without limit. Returns the kept (elevation, azimuth, ratio)."""
    def candidates():
        while True:
            elev = rng.uniform(0.0, math.pi / 2, batch)
            azim = rng.uniform(0.0, 2 * math.pi, batch)
            rng.uniform(1.0, 1.0, batch)                          # the camera distance
            fov = np.clip(math.pi / 2 * (1 - np.abs(rng.normal(0.0, math.pi / 6, batch))),
                          0.0, math.pi)
            ratio = np.full(batch, np.nan)                        # fov 0: never inside
            ratio[fov > 0] = fraction(elev[fov > 0], azim[fov > 0], fov[fov > 0])
            yield from zip(elev, azim, ratio)

    stream, kept = candidates(), []
    for _ in range(100):
        for _ in range(100):
            elev, azim, ratio = next(stream)
            if args.view_min < ratio < args.view_max:
                kept.append((elev, azim, ratio))
                break
        else:
            args.view_min -= 0.01
            args.view_max += 0.01
    return kept


def test_carry_over_reproduces_the_released_bounds_sequence(scan, tiny_clip):
    settings = StylizeSettings(**SEARCH, search_bounds="carry_over")
    result = stylize(scan, {"bag": "red leather bag", "floor": "wooden floor"}, settings,
                     tiny_clip)
    unit, _, _ = normalize_vertices(scan.vertices)
    args = SimpleNamespace(view_min=0.25, view_max=0.70)          # the released argparse values
    for report, category in zip(result.categories, (BAG, FLOOR)):
        alone = RenderContext(unit, scan.faces[category_faces(scan.faces, scan.labels, category,
                                                              "all")])

        def fraction(elev, azim, fov):
            cams = lasst_cameras(elev, azim, np.ones_like(elev), np.zeros(3), fov, 32)
            return (alone.cast(cams)[0] != INVALID_ID).reshape(len(elev), -1).mean(axis=1)

        rng, _ = seeded(settings, category)
        kept = released_views(fraction, rng, args, settings.search_batch)
        assert report.ratio_bounds == (round(args.view_min, 4), round(args.view_max, 4))
        assert [(v.elevation, v.azimuth, v.ratio) for v in report.views] == kept
    bag, floor = result.categories
    # the bag's lower bound went below 0: views that show nothing of it were kept, and the
    # floor started from the bag's bounds
    assert sum(v.ratio == 0 for v in bag.views) > 0
    assert any(v.ratio < 0.25 for v in floor.views)


def test_default_bounds_are_per_category_and_do_not_depend_on_order(scan, tiny_clip):
    settings = StylizeSettings(**SEARCH)
    bag_first = stylize(scan, {"bag": "red leather bag", "floor": "wooden floor"}, settings,
                        tiny_clip)
    floor_first = stylize(scan, {"floor": "wooden floor", "bag": "red leather bag"}, settings,
                          tiny_clip)
    by_name = {c.name: c for c in floor_first.categories}
    for cat in bag_first.categories:
        assert cat.views == by_name[cat.name].views
        assert cat.ratio_bounds == by_name[cat.name].ratio_bounds
    bag, floor = bag_first.categories
    assert floor.ratio_bounds == (0.25, 0.7)
    assert bag.ratio_bounds[0] == 0.0 and bag.ratio_bounds[1] > 0.7   # held at 0 while widening
    assert min(v.ratio for v in bag.views) > 0
