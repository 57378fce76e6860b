"""`lasst label`: structure from geometry, objects from a text-prompted segmenter, the label file."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from lasst.cli import main
from lasst.labeling import read_sidecar, sidecar_path
from lasst.labeling.objects import (decide_labels, fuse_view_scores, labelling_cameras,
                                    resolve_find_terms)
from lasst.labeling.segmenter import load_segmenter
from lasst.labeling.structure import label_structure
from lasst.scene import load_scene
from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb, write_scan_obj, write_scan_ply
from lasst.testing import save_tiny_clipseg


def iou(pred, truth, category):
    a, b = pred == category, truth == category
    return (a & b).sum() / max((a | b).sum(), 1)


def _turned(room, yaw):
    """The same room turned about its vertical axis (walls no longer along x and y)."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return dataclasses.replace(room, vertices=room.vertices @ rot.T)


VARIANTS = [
    ("glb", "+y", True), ("glb", "+y", False), ("obj", "+y", True), ("obj", "+z", False),
    ("obj", "+y", False), ("ply", "+z", True), ("ply", "+y", False), ("ply", "-z", False),
]


@pytest.fixture(scope="module")
def rooms():
    return {
        "plain": make_scan_room(seed=0, noise=0.004),
        "noisy, no ceiling": make_scan_room(seed=1, size=(6.0, 3.5, 2.8), noise=0.01,
                                            ceiling=False),
        "turned 25 degrees": _turned(make_scan_room(seed=2, noise=0.006), math.radians(25)),
    }


@pytest.mark.parametrize("kind,up,textured", VARIANTS)
def test_structure_iou_and_up_axis_every_variant(rooms, tmp_path, kind, up, textured):
    writer = {"glb": write_scan_glb, "obj": write_scan_obj, "ply": write_scan_ply}[kind]
    for name, room in rooms.items():
        path = writer(room, tmp_path / f"room.{kind}", up=up, textured=textured)
        scene = load_scene(path)
        result = label_structure(scene)
        assert result.up_axis == up, name
        floor = iou(result.labels, room.labels, 2)
        wall = iou(result.labels, room.labels, 1)
        assert floor >= 0.95, (name, floor)
        assert wall >= 0.95, (name, wall)
        if name == "noisy, no ceiling":
            assert result.ceiling_height is None
            assert (result.labels != 22).all()
        else:
            assert iou(result.labels, room.labels, 22) >= 0.95
            assert result.ceiling_height == pytest.approx(2.6, abs=0.03)  # along the up direction
        assert result.floor_height == pytest.approx(0.0, abs=0.03)
        assert result.walls >= 4
        # nothing but structure: furniture, the lamp and the picture stay unlabelled
        furniture = ~np.isin(room.labels, (1, 2, 22))
        assert (result.labels[furniture] == 0).mean() > 0.97, name


def test_given_up_axis_wins(rooms, tmp_path):
    room = rooms["plain"]
    path = write_scan_ply(room, tmp_path / "room.ply", up="+y", textured=False)
    scene = load_scene(path, up="y")
    result = label_structure(scene)
    assert result.up_how == "given" and result.up_axis == "+y"
    # the wrong axis, given on purpose, finds a "floor" that is a wall
    wrong = label_structure(load_scene(path), up="+z")
    assert iou(wrong.labels, room.labels, 2) < 0.5


def test_find_terms_map_to_nyu40():
    targets = resolve_find_terms(["sofa", "fridge", "Night Stand", "wooden tables"])
    assert [(t.text, t.category.name) for t in targets] == [
        ("sofa", "sofa"), ("fridge", "refrigerator"), ("Night Stand", "nightstand"),
        ("wooden tables", "table")]
    free = resolve_find_terms(["leather couch", "tall floor lamp", "telivision"])
    assert [t.category.name for t in free] == ["sofa", "lamp", "television"]
    assert free[0].text == "leather couch"    # the segmenter is prompted with the user's words
    with pytest.raises(ValueError, match="'spaceship' maps to no NYU40 category"):
        resolve_find_terms(["spaceship"])
    with pytest.raises(ValueError, match="maps to no NYU40"):
        resolve_find_terms(["unlabelled"])
    with pytest.raises(ValueError, match="both map to sofa"):
        resolve_find_terms(["sofa", "couch"])


def test_fusion_recovers_objects_from_perfect_score_maps(rooms):
    """Score maps that are exactly the rendered ground truth must vote each vertex right; maps
    below the confidence threshold leave vertices unlabelled."""
    from lasst.gravity import face_geometry
    from lasst.pipeline import normalize_vertices
    from lasst.render import RenderContext, face_labels, rasterize

    room = rooms["plain"]
    scene = load_scene_from_room(room)
    structural = np.isin(room.labels, (1, 22))
    faces = scene.faces[~structural[scene.faces].all(axis=1)]
    unit, _, _ = normalize_vertices(scene.vertices)
    normals, _, centroids = face_geometry(unit, faces)
    cams = labelling_cameras(24, math.pi / 3, 224, (1.0, 1.0), seed=0)
    frags = rasterize(RenderContext(unit, faces), cams)
    per_face = face_labels(faces, room.labels)
    wanted = [6, 7, 35]
    shown = per_face[frags.face_ids.clamp(min=0).numpy()]
    shown[frags.face_ids.numpy() < 0] = 0
    probs = torch.stack([torch.from_numpy((shown == k).astype(np.float32)) for k in wanted], 1)
    scores, weight = fuse_view_scores(scene.n_vertices, normals, centroids, cams, frags, probs)
    labels = decide_labels(scores, weight, wanted, min_confidence=0.5)
    for k in wanted:
        assert iou(labels, room.labels, k) > 0.8, k
    assert ((labels > 0) & ~np.isin(room.labels, wanted)).sum() < 0.05 * (labels > 0).sum()
    assert (labels[weight == 0] == 0).all()
    faint = decide_labels(scores * 0.4, weight, wanted, min_confidence=0.5)
    assert (faint == 0).all()


def load_scene_from_room(room):
    from lasst.scene import Scene

    return Scene(vertices=room.vertices, faces=room.faces, colors=room.colors,
                 labels=np.zeros(len(room.vertices), dtype=np.int64), source="scan room")


@pytest.fixture(scope="module")
def tiny_clipseg_dir(tmp_path_factory):
    return save_tiny_clipseg(tmp_path_factory.mktemp("tiny_clipseg"))


def test_segmenter_loads_only_real_clipseg(tiny_clipseg_dir, tiny_clip_dir, tmp_path):
    from lasst.clip import ModelUnavailableError

    seg = load_segmenter(str(tiny_clipseg_dir), device="cpu")
    probs = seg.probabilities(torch.rand(3, 40, 40, 3), ["sofa", "table"])
    assert probs.shape == (3, 2, 40, 40) and 0 <= probs.min() and probs.max() <= 1
    with pytest.raises(ModelUnavailableError, match="is a clip model, not CLIPSeg"):
        load_segmenter(str(tiny_clip_dir))
    with pytest.raises(ModelUnavailableError, match="segmentation model .* no such directory"):
        load_segmenter(str(tmp_path / "nowhere"))
    # a checkpoint without its decoder would run on random weights: refused
    from safetensors.torch import load_file, save_file

    broken = tmp_path / "broken"
    save_tiny_clipseg(broken)
    weights = load_file(broken / "model.safetensors")
    save_file({k: v for k, v in weights.items() if not k.startswith("decoder.")},
              broken / "model.safetensors", metadata={"format": "pt"})
    with pytest.raises(ModelUnavailableError, match="refusing to run it with random ones"):
        load_segmenter(str(broken))


def test_label_command_writes_labels_and_sidecar(tiny_clipseg_dir, rooms, tmp_path):
    room = rooms["plain"]
    glb = write_scan_glb(room, tmp_path / "room.glb")
    out = tmp_path / "labels.txt"
    rc = main(["label", str(glb), "-o", str(out), "--find", "leather couch", "lamp",
               "--segmenter", str(tiny_clipseg_dir), "--views", "6", "--device", "cpu"])
    assert rc == 0
    labels = np.loadtxt(out, dtype=np.int64)
    assert labels.shape == (len(room.vertices),)
    assert iou(labels, room.labels, 2) >= 0.95 and iou(labels, room.labels, 1) >= 0.95
    assert set(np.unique(labels)) <= {0, 1, 2, 6, 22, 35}
    side = read_sidecar(out)
    assert side == json.loads(sidecar_path(out).read_text())
    assert side["predicted"] is True and side["labels_file"] == "labels.txt"
    assert side["structure"]["up_axis"] == "+y" and side["structure"]["walls"] >= 4
    assert side["objects"]["model"] == str(tiny_clipseg_dir)
    assert [f["category"] for f in side["objects"]["find"]] == ["sofa", "lamp"]
    assert side["objects"]["find"][0]["text"] == "leather couch"
    assert side["scene"]["vertices"] == len(room.vertices)
    assert side["counts"] == {str(int(k)): int(v) for k, v in
                              zip(*np.unique(labels, return_counts=True))}
    # the file is the --labels format stylize reads
    assert np.array_equal(load_scene(glb, labels=out).labels, labels)


def test_label_without_find_needs_no_model(rooms, tmp_path):
    glb = write_scan_glb(rooms["plain"], tmp_path / "room.glb")
    out = tmp_path / "labels.txt"
    assert main(["label", str(glb), "-o", str(out), "--segmenter", str(tmp_path / "none")]) == 0
    side = read_sidecar(out)
    assert side["objects"] is None


@pytest.mark.parametrize("case", ["unknown category", "missing texture", "no geometry",
                                  "missing model"])
def test_label_bad_input_writes_nothing(rooms, tmp_path, capsys, case):
    room = rooms["plain"]
    scene_path = write_scan_obj(room, tmp_path / "room.obj", up="+y")
    args = ["label", str(scene_path), "-o", str(tmp_path / "labels.txt")]
    if case == "unknown category":
        args += ["--find", "sofa", "spaceship"]
    elif case == "missing texture":
        (tmp_path / "room.png").unlink()
    elif case == "no geometry":
        args[1] = str(tmp_path / "empty.glb")
        (tmp_path / "empty.glb").write_bytes(b"glTF\x02\x00\x00\x00\x0c\x00\x00\x00")
    else:
        args += ["--find", "sofa", "--segmenter", str(tmp_path / "no-model")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lasst: error: "), err
    assert not (tmp_path / "labels.txt").exists()
    assert not sidecar_path(tmp_path / "labels.txt").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".labels")]


def test_find_checks_its_segmenter_before_reading_the_scene(tmp_path, capsys):
    """A missing segmenter is the first thing said, before the (long) loading of the scene:
    here the scene would fail too, and the segmenter's sentence comes instead."""
    broken = tmp_path / "room.ply"
    broken.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    args = ["label", str(broken), "-o", str(tmp_path / "labels.txt"), "--find", "sofa",
            "--segmenter", str(tmp_path / "no-model")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "no-model" in err and "segment" in err, err
    assert not (tmp_path / "labels.txt").exists()
