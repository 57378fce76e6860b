"""The structure labeller on every labelled real scan in ../shared/scans (ScanNet scene0470_00,
three 3RScan bathrooms), labels withheld; 3RScan files read as they are published; the up axis
of a phone scan and of each file convention.

The figures are a little under what the labeller reaches (benchmarks/results/labels-cpu-epyc.json);
the wall figures fail when walls are not required to reach the top of what is scanned above and
behind them (cabinets, doors, shower curtains standing in front of a wall), or to be as flat
as the floor is level (curtains); the floor figures fail when a floor vertex may stand the whole
tolerance above the floor's level rather than a few of its measured roughnesses (box bottoms,
mats), when shower trays and box tops are not taken off the floor, or when the floor keeps
the faces it grows into across a 3RScan cut (the feet of toilets, baths and cabinets)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lasst.cli import main
from lasst.gravity import convention_up
from lasst.labeling import read_sidecar
from lasst.labeling.scores import class_scores, labelled_scan
from lasst.labeling.structure import label_structure
from lasst.scene import load_scene

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"
RSCAN = "labels.instances.annotated.v2.ply"
PHONE = SCANS / "phonescan_washroom" / "textured_output.obj"

#: scan -> (floor IoU, wall IoU) it must hold.
HOLDS = {
    "scene0470_00": (0.89, 0.68),
    "3rscan_0ad2d3a1": (0.86, 0.60),
    "3rscan_0ad2d3a3": (0.90, 0.67),
    "3rscan_0ad2d3a7": (0.82, 0.70),
}
#: scan -> ceiling IoU it must hold (3rscan_0ad2d3a1's is lowered over most of the room, slanted
#: above the rest; scene0470_00 stops below its ceiling).
CEILINGS = {"3rscan_0ad2d3a1": 0.45, "3rscan_0ad2d3a3": 0.84, "3rscan_0ad2d3a7": 0.85}


def _needs(path: Path):
    return pytest.mark.skipif(not path.exists(), reason=f"the real scan {path} is not there "
                              "(../shared/scans beside the repository)")


@pytest.fixture(scope="module")
def labelled():
    """Each scan labelled with its labels withheld (every vertex given as 0)."""
    out = {}
    for name in HOLDS:
        if not (SCANS / name).is_dir():
            continue
        mesh, truth = labelled_scan(SCANS / name)
        scene = load_scene(mesh)
        withheld = dataclasses.replace(scene, labels=np.zeros(scene.n_vertices, np.int64))
        out[name] = (label_structure(withheld), truth)
    return out


@pytest.mark.parametrize("name", sorted(HOLDS))
def test_structure_holds_on_real_scans(labelled, name):
    if name not in labelled:
        pytest.skip(f"the real scan {SCANS / name} is not there")
    result, truth = labelled[name]
    scores = class_scores(result.labels, truth)
    floor, wall = HOLDS[name]
    assert scores["floor"]["iou"] >= floor, scores["floor"]
    assert scores["wall"]["iou"] >= wall, scores["wall"]
    assert result.up_axis == "+z"


@pytest.mark.parametrize("name", sorted(CEILINGS))
def test_ceiling_found_where_scanned(labelled, name):
    if name not in labelled:
        pytest.skip(f"the real scan {SCANS / name} is not there")
    result, truth = labelled[name]
    assert class_scores(result.labels, truth)["ceiling"]["iou"] >= CEILINGS[name]


@_needs(SCANS / "3rscan_0ad2d3a1" / RSCAN)
def test_curtains_stay_off_the_walls_only_by_the_flatness_rule(monkeypatch):
    """Bathroom A's curtains hang along its walls from the floor to near the top: without the
    rule that a wall is as flat as the scan's floor is level, they are walls and its figure
    fails."""
    from lasst.labeling import walls

    mesh, truth = labelled_scan(SCANS / "3rscan_0ad2d3a1")
    scene = load_scene(mesh)
    withheld = dataclasses.replace(scene, labels=np.zeros(scene.n_vertices, np.int64))
    monkeypatch.setattr(walls, "_CRUMPLED", np.inf)
    monkeypatch.setattr(walls, "_FOLDED", np.inf)
    labels = label_structure(withheld).labels
    scores = class_scores(labels, truth)
    assert scores["wall"]["iou"] < HOLDS["3rscan_0ad2d3a1"][1], scores["wall"]
    assert (labels[np.isin(truth, (16, 28))] == 1).mean() > 0.3   # curtain, shower curtain


@pytest.mark.parametrize("name", ["3rscan_0ad2d3a3", "3rscan_0ad2d3a7"])
def test_min_confidence_trades_recall_for_precision(labelled, name):
    if name not in labelled:
        pytest.skip(f"the real scan {SCANS / name} is not there")
    result, truth = labelled[name]
    for k in (1, 2):
        mine = result.labels == k
        sure = mine & (result.confidence >= 0.75)
        # what is wrong among the sure vertices is a fair share less than among all of them
        # (the floor's precision is near 1 already: its errors count, not its precision)
        wrong_sure, wrong_all = (truth[sure] != k).mean(), (truth[mine] != k).mean()
        assert wrong_sure < 0.8 * wrong_all, (k, wrong_sure, wrong_all)
        assert (sure & (truth == k)).sum() < (mine & (truth == k)).sum(), k


@pytest.mark.parametrize("name", ["3rscan_0ad2d3a1", "3rscan_0ad2d3a7"])
def test_walls_bound_the_room_only_by_reaching_the_top(monkeypatch, name):
    """A door standing open, a shower screen or a cabinet's front is vertical and planar too,
    but stops below the wall that goes on above and behind it: without the rule that a wall
    reaches the top of what is scanned there, they are walls and the figure fails."""
    from lasst.labeling import walls

    if not (SCANS / name).is_dir():
        pytest.skip(f"the real scan {SCANS / name} is not there")
    mesh, truth = labelled_scan(SCANS / name)
    scene = load_scene(mesh)
    withheld = dataclasses.replace(scene, labels=np.zeros(scene.n_vertices, np.int64))
    monkeypatch.setattr(walls, "_TOP_GAP", np.inf)
    scores = class_scores(label_structure(withheld).labels, truth)
    assert scores["wall"]["iou"] < HOLDS[name][1], scores["wall"]


@pytest.mark.parametrize("name", ["3rscan_0ad2d3a3"])
def test_floor_vertices_stay_within_the_floors_measured_roughness(monkeypatch, name):
    """The bottom edges of boxes, mats and trays stand a few centimetres above a bathroom's
    floor: a vertex joins the floor only within a few of the floor's own roughnesses of its
    local level; allowed the whole tolerance (1 % of the height, 3.5 cm here) they are floor
    and the figure falls. On a cut mesh the rule that the floor stops at the cuts of what
    stands on it takes most of those rows off too, so it is switched off here: an uncut mesh
    (a phone scan, a ScanNet one) has only the height rule."""
    from lasst.labeling import structure

    if not (SCANS / name).is_dir():
        pytest.skip(f"the real scan {SCANS / name} is not there")
    mesh, truth = labelled_scan(SCANS / name)
    scene = load_scene(mesh)
    withheld = dataclasses.replace(scene, labels=np.zeros(scene.n_vertices, np.int64))
    monkeypatch.setattr(structure, "_PIECE_SHARE", 0.0)
    measured = class_scores(label_structure(withheld).labels, truth)["floor"]
    monkeypatch.setattr(structure, "_OPEN_K", 4.0)
    monkeypatch.setattr(structure, "_SEAM_K", 8.0)
    loose = class_scores(label_structure(withheld).labels, truth)["floor"]
    assert loose["iou"] < measured["iou"] - 0.02, (loose, measured)
    assert loose["precision"] < measured["precision"] - 0.02, (loose, measured)


@_needs(SCANS / "3rscan_0ad2d3a1" / RSCAN)
def test_shower_tray_and_box_stay_off_the_floor_only_by_their_rule(monkeypatch):
    """Bathroom A's shower tray lies at the floor's level inside a rim a few centimetres high,
    and a box top stands 6 cm up; the floor grows into both. Without the rule that takes off a
    piece at the floor's level reached only over a rim, and a raised piece with the floor below
    its outline, they are floor and the figure fails."""
    from lasst.labeling import structure

    mesh, truth = labelled_scan(SCANS / "3rscan_0ad2d3a1")
    scene = load_scene(mesh)
    withheld = dataclasses.replace(scene, labels=np.zeros(scene.n_vertices, np.int64))
    monkeypatch.setattr(structure, "_BASIN_SHARE", np.inf)
    labels = label_structure(withheld).labels
    scores = class_scores(labels, truth)
    assert scores["floor"]["iou"] < HOLDS["3rscan_0ad2d3a1"][0], scores["floor"]
    assert (labels[truth == 38] == 2).mean() > 0.5   # otherstructure: the shower tray


@pytest.mark.parametrize("name", ["3rscan_0ad2d3a1", "3rscan_0ad2d3a3"])
def test_floor_stops_at_the_cuts_of_what_stands_on_it(monkeypatch, name):
    """3RScan cuts its mesh into one piece per object; welded, the floor grows across the cut
    into the first rows of a toilet's, a bath's or a cabinet's faces, which lean as they rise.
    Without the rule that the floor's faces on a piece it barely covers are that piece's, the
    copies of the outline's vertices on the objects' side are floor and the figure fails."""
    from lasst.labeling import structure

    if not (SCANS / name).is_dir():
        pytest.skip(f"the real scan {SCANS / name} is not there")
    mesh, truth = labelled_scan(SCANS / name)
    scene = load_scene(mesh)
    withheld = dataclasses.replace(scene, labels=np.zeros(scene.n_vertices, np.int64))
    monkeypatch.setattr(structure, "_PIECE_SHARE", 0.0)
    scores = class_scores(label_structure(withheld).labels, truth)
    assert scores["floor"]["iou"] < HOLDS[name][0], scores["floor"]
    assert scores["floor"]["precision"] < 0.93, scores["floor"]


@_needs(SCANS / "3rscan_0ad2d3a1" / RSCAN)
def test_rscan_file_reads_nyu40_not_instance_ids():
    from plyfile import PlyData

    path = SCANS / "3rscan_0ad2d3a1" / RSCAN
    scene = load_scene(path)
    vertex = PlyData.read(str(path))["vertex"]
    assert np.array_equal(scene.labels, np.asarray(vertex["NYU40"]))
    assert not np.array_equal(scene.labels, np.asarray(vertex["objectId"]))   # instance ids
    assert int((scene.labels == 1).sum()) == 8346 and int((scene.labels == 2).sum()) == 2901
    # the folder as published (with its semseg.v2.json) loads too
    assert load_scene(path.parent).n_vertices == scene.n_vertices


@_needs(SCANS / "3rscan_0ad2d3a7" / RSCAN)
def test_label_command_on_rscan_file(tmp_path):
    out = tmp_path / "labels.txt"
    assert main(["label", str(SCANS / "3rscan_0ad2d3a7" / RSCAN), "-o", str(out)]) == 0
    side = read_sidecar(out)["structure"]
    assert side["up_axis"] == "+z" and "3RScan" in side["up_how"]
    assert side["ceiling_height"] is not None


@_needs(PHONE)
def test_phone_scan_is_y_up_with_the_floor_at_the_bottom(tmp_path, caplog):
    import logging

    out = tmp_path / "labels.txt"
    with caplog.at_level(logging.INFO, logger="lasst"):
        assert main(["label", str(PHONE), "-o", str(out)]) == 0
    assert "up axis +y (3D Scanner App" in caplog.text
    side = read_sidecar(out)["structure"]
    assert side["up_axis"] == "+y"
    labels = np.loadtxt(out, dtype=np.int64)
    import trimesh

    y = np.asarray(trimesh.load(PHONE, force="mesh", process=False).vertices)[:, 1]
    height = y.max() - y.min()
    assert side["floor_height"] < y.min() + 0.1 * height
    floor_y = y[labels == 2] if len(y) == len(labels) else None
    if floor_y is not None:
        assert np.median(floor_y) < y.min() + 0.1 * height


@pytest.mark.parametrize("name, head, axis, app", [
    ("room.glb", b"glTF\x02\x00\x00\x00", "+y", "glTF"),
    ("scan.obj", b"# Apple ModelI/O OBJ File: scan\nmtllib scan.mtl\n", "+y", "ARKit"),
    ("export.obj", b"# Created by Polycam\nv 0 0 0\n", "+y", "Polycam"),
    ("model.gltf", b'{"asset": {"generator": "Scaniverse"}}', "+y", "glTF"),
    ("mesh.obj", b"# Scaniverse export\nv 0 0 0\n", "+y", "Scaniverse"),
    ("textured_output.obj", b"mtllib textured_output.mtl\nv 0 0 0\n", "+y", "3D Scanner App"),
    ("scene0000_00_vh_clean_2.ply", b"ply\n", "+z", "ScanNet"),
    ("mesh.refined.v2.obj", b"v 0 0 0\n", "+z", "3RScan"),
])
def test_up_axis_conventions(tmp_path, name, head, axis, app):
    said = convention_up(tmp_path / name, head)
    assert said is not None and said[0] == axis and app in said[1]


def test_a_file_that_says_nothing_leaves_it_to_geometry(tmp_path):
    assert convention_up(tmp_path / "room.obj", b"v 0 0 0\nf 1 2 3\n") is None


@_needs(SCANS / "3rscan_0ad2d3a3" / RSCAN)
def test_stylize_takes_a_rscan_scan_as_published(tmp_path, tiny_clip_dir):
    """`lasst stylize` on a 3RScan folder as released (its labels.instances.annotated.v2.ply
    beside semseg.v2.json): the floor, NYU40 2 in the `NYU40` property, is styled, and nothing
    else changes colour."""
    from lasst.scene import read_obj

    folder = SCANS / "3rscan_0ad2d3a3"
    out = tmp_path / "out"
    assert main(["stylize", str(folder), "--prompt", "floor=wooden floor", "--clip",
                 str(tiny_clip_dir), "--iterations", "2", "--image-size", "64", "--max-views", "8",
                 "--search-candidates", "40", "--search-image-size", "32", "--fourier-features",
                 "16", "--mlp-width", "32", "-o", str(out)]) == 0
    scene = load_scene(folder / RSCAN)
    _, _, colours = read_obj(out / "scene.obj")
    assert len(colours) == scene.n_vertices
    floor = scene.labels == 2
    assert floor.sum() == 1920
    before = scene.colors
    # two iterations of a tiny model move the floor's colour a little, and nothing else at all
    moved = np.abs(colours - before).max(axis=1)
    assert moved[floor].min() > 1e-4, moved[floor].min()
    assert moved[~floor].max() < 1e-5, moved[~floor].max()
