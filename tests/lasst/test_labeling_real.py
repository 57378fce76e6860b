"""The structure labeller on a real ScanNet room (labels withheld) and on synthetic rooms with
the hard cases of real scans: warped floor, noisy normals, a doorway with the corridor scanned
beyond it, a wardrobe flush against a wall, no ceiling. Each holds the figures the labeller must
keep; the per-vertex confidence must mean something (the surer, the more precise)."""

from pathlib import Path

import numpy as np
import pytest

from lasst.cli import main
from lasst.labeling import confidence_path, label_scene, read_confidence, read_sidecar
from lasst.labeling.scores import class_scores, scannet_truth
from lasst.labeling.structure import label_structure
from lasst.scene import Scene, load_scene
from lasst.testing.synthetic_scans import make_scan_room, write_scan_ply

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"
SCENE0470 = SCANS / "scene0470_00" / "scene0470_00_vh_clean_2.ply"
needs_scan = pytest.mark.skipif(
    not SCENE0470.is_file(),
    reason=f"the real ScanNet scan scene0470_00 is not at {SCENE0470} (../shared/scans beside "
           "the repository)")


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """`lasst label` on scene0470_00 as a new user runs it: the mesh alone, default options."""
    out = tmp_path_factory.mktemp("real") / "labels.txt"
    assert main(["label", str(SCENE0470), "-o", str(out)]) == 0
    return out, np.loadtxt(out, dtype=np.int64), scannet_truth(SCENE0470)


@needs_scan
def test_real_scan_floor_and_walls_hold(real_run):
    out, labels, truth = real_run
    scores = class_scores(labels, truth)
    assert scores["floor"]["iou"] >= 0.90, scores["floor"]
    assert scores["wall"]["iou"] >= 0.60, scores["wall"]
    # the scan stops at 1.37 m: there is no ceiling to find
    assert scores["ceiling"]["predicted"] == 0
    side = read_sidecar(out)
    assert side["structure"]["up_axis"] == "+z" and side["structure"]["ceiling_height"] is None
    # the floor of this room is warped: its height was found within the spread of its vertices
    floor_z = load_scene(SCENE0470).vertices[truth == 2, 2]
    height = side["structure"]["floor_height"]
    assert np.percentile(floor_z, 5) < height < np.percentile(floor_z, 95)


@needs_scan
def test_real_scan_confidence_ranks_precision(real_run):
    out, labels, truth = real_run
    side = read_sidecar(out)
    assert side["confidence_file"] == confidence_path(out).name
    conf = read_confidence(out, len(labels))
    assert conf.shape == labels.shape and 0 <= conf.min() and conf.max() <= 1
    for k in (1, 2):
        mine = labels == k
        sure = mine & (conf >= 0.9)
        precision_all = (truth[mine] == k).mean()
        precision_sure = (truth[sure] == k).mean()
        assert sure.sum() > 0.3 * mine.sum(), k
        # this room's doors, windows and whiteboards lie in its walls' planes, as flat as the
        # wall: geometry is as sure of them as of the wall (what it is unsure of, folded
        # surfaces, it leaves off; the 3RScan rooms show the ranking: test_labeling_rscan)
        if k == 2:
            assert precision_sure > precision_all + 0.02, (k, precision_sure, precision_all)
        else:
            assert precision_sure > precision_all - 0.005, (k, precision_sure, precision_all)


@needs_scan
def test_real_scan_min_confidence_drops_unsure_structure(real_run, tmp_path):
    first, labels, truth = real_run
    out = tmp_path / "sure.txt"
    assert main(["label", str(SCENE0470), "-o", str(out), "--min-confidence", "0.9"]) == 0
    sure = np.loadtxt(out, dtype=np.int64)
    conf = read_confidence(out, len(sure))
    for k in (1, 2):
        assert (sure == k).sum() < 0.9 * (labels == k).sum(), k
        # walls: as sure of the doors and whiteboards in their planes as of the wall (above)
        worse = 0.005 if k == 1 else 0.0
        assert (truth[sure == k] == k).mean() > (truth[labels == k] == k).mean() - worse, k
    # what was dropped says how unsure it was: one minus the structure label's confidence
    dropped = (labels > 0) & (sure == 0)
    before = read_confidence(first, len(labels))
    assert dropped.any() and (before[dropped] < 0.9 + 1e-3).all()   # written to 3 decimals
    assert np.allclose(conf[dropped], 1 - before[dropped], atol=2e-3)
    assert read_sidecar(out)["structure"]["min_confidence"] == 0.9
    assert read_sidecar(out)["structure"]["unsure_vertices"] == int(dropped.sum())


HARD = {
    "warped floor 8 cm, noisy": dict(seed=4, noise=0.008, warp=0.08),
    "doorway and corridor beyond, wardrobe against a wall": dict(seed=5, noise=0.006,
                                                                  doorway=True, wardrobe=True),
    "all hard cases, no ceiling": dict(seed=3, noise=0.008, warp=0.08, doorway=True,
                                       wardrobe=True, ceiling=False),
}


@pytest.mark.parametrize("name", list(HARD))
def test_synthetic_hard_cases_hold(name, tmp_path):
    room = make_scan_room(**HARD[name])
    scene = load_scene(write_scan_ply(room, tmp_path / "room.ply", up="+z", textured=False))
    result = label_structure(scene)
    scores = class_scores(result.labels, room.labels)
    assert scores["floor"]["iou"] >= 0.95, scores["floor"]
    assert scores["wall"]["iou"] >= 0.95, scores["wall"]
    if HARD[name].get("ceiling", True):
        assert scores["ceiling"]["iou"] >= 0.95, scores["ceiling"]
    else:
        assert scores["ceiling"]["predicted"] == 0
    # the wardrobe, the picture in front of its wall, the lamp and the sofa stay off the walls
    furniture = ~np.isin(room.labels, (1, 2, 22))
    assert (result.labels[furniture] == 0).mean() > 0.97
    assert result.confidence.shape == result.labels.shape
    assert (result.confidence[result.labels > 0] >= 0.25).all()


def test_structure_is_deterministic_for_a_seed():
    room = make_scan_room(**HARD["all hard cases, no ceiling"])
    scene = Scene(vertices=room.vertices, faces=room.faces, colors=room.colors,
                  labels=np.zeros(len(room.vertices), dtype=np.int64), source="room")
    a, b = label_scene(scene, seed=3), label_scene(scene, seed=3)
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.confidence, b.confidence)
