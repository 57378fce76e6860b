"""``labels=auto`` on ``POST /scenes`` and the result mesh in every format, on the real service
(uvicorn on PostgreSQL + Redis, a Celery worker process).

The rooms are phone-scan-like (:mod:`lasst.testing.synthetic_scans`): single-sided walls, floor and
ceiling, furniture open at the bottom, a picture a few centimetres in front of a wall, no labels
in the file; one is stored z-up, one y-up.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from lasst_server_testlib import FAST_OPTIONS


def _iou(pred: np.ndarray, gt: np.ndarray, label: int) -> float:
    a, b = pred == label, gt == label
    return float((a & b).sum() / max(1, (a | b).sum()))


@pytest.fixture(scope="module")
def scan_room():
    from lasst.testing.synthetic_scans import make_scan_room

    return make_scan_room(seed=2, step=0.25)


@pytest.fixture(scope="module")
def scan_files(scan_room, tmp_path_factory):
    from lasst.testing.synthetic_scans import write_scan_ply

    d = tmp_path_factory.mktemp("scans")
    return {up: write_scan_ply(scan_room, d / f"phone_scan_{up[-1]}up.ply", up=up, textured=False)
            for up in ("+z", "+y")}


def _upload_auto(service, mesh, **fields):
    files = {"mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream")}
    return service.client.post("/scenes", files=files,
                               data={"dataset": "other", "labels": "auto", **fields})


@pytest.mark.parametrize("up", ["+z", "+y"])
def test_labels_auto_predicts_structure_and_records_how(pg_service, scan_room, scan_files, up):
    from lasst.labeling import SIDECAR_FORMAT, read_sidecar
    from lasst.scene import load_labels

    r = _upload_auto(pg_service, scan_files[up])
    assert r.status_code == 201, r.text
    scene = r.json()
    names = {c["name"] for c in scene["categories"]}
    assert {"wall", "floor", "ceiling"} <= names, scene["categories"]
    assert scene["has_labels"] is True
    how = scene["labels_provenance"]
    assert how["format"] == SIDECAR_FORMAT and how["predicted"] is True
    assert how["structure"]["up_axis"] == up and how["structure"]["walls"] >= 4
    assert how["objects"] is None
    assert how["scene"]["source"] == scan_files[up].name  # the client's name, no server path
    assert "staging" not in json.dumps(how)

    # Stored as `lasst label` writes it: the label file and its sidecar beside it.
    labels_file = pg_service.data_dir / "scenes" / scene["id"] / "mesh.txt"
    predicted = load_labels(labels_file, scene["num_vertices"])
    assert read_sidecar(labels_file) == how
    assert _iou(predicted, scan_room.labels, 2) >= 0.95
    assert _iou(predicted, scan_room.labels, 1) >= 0.85
    assert {c["name"]: c["vertices"] for c in scene["categories"]}["floor"] == int((predicted == 2).sum())

    again = pg_service.client.get(f"/scenes/{scene['id']}").json()
    assert again["labels_provenance"] == how


def test_labels_auto_on_a_textured_yup_glb(pg_service, scan_room, tmp_path):
    """A phone scan as scanner apps export it: GLB, y-up, textured, several meshes under node
    transforms, no labels."""
    from lasst.testing.synthetic_scans import write_scan_glb

    glb = write_scan_glb(scan_room, tmp_path / "scan.glb", up="+y")
    files = {"mesh": ("scan", glb.read_bytes(), "model/gltf-binary")}  # no suffix: by content
    r = pg_service.client.post("/scenes", files=files, data={"labels": "auto"})
    assert r.status_code == 201, r.text
    scene = r.json()
    assert scene["num_vertices"] == len(scan_room.vertices) and scene["has_colors"]
    assert {"wall", "floor", "ceiling"} <= {c["name"] for c in scene["categories"]}
    assert scene["labels_provenance"]["structure"]["up_axis"] == "+y"  # in the file's own frame
    assert (pg_service.data_dir / "scenes" / scene["id"] / "mesh.glb").is_file()
    # the labels were predicted: no warning says the scene has none
    assert not [w for w in scene["warnings"] if "no semantic labels" in w], scene["warnings"]


def test_uploaded_labels_have_no_provenance(pg_service, scannet_pair):
    mesh, labels = scannet_pair
    r = pg_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    assert r.json()["labels_provenance"] is None


def test_bad_labels_values_are_one_sentence_and_leave_nothing(pg_service, scan_files, scannet_pair):
    mesh = scan_files["+z"]
    before = (pg_service.count_rows("scenes"), sorted(pg_service.stored_files()))
    r = _upload_auto(pg_service, mesh, labels="guess")
    assert r.status_code == 422
    assert r.json()["detail"] == "labels must be a label file or the value 'auto', got 'guess'"
    _, labels = scannet_pair
    files = {"mesh": (mesh.name, mesh.read_bytes()), "labels": (labels.name, labels.read_bytes())}
    r = pg_service.client.post("/scenes", files=files, data={"labels": "auto"})
    assert r.status_code == 422 and "more than once" in r.json()["detail"], r.text
    assert (pg_service.count_rows("scenes"), sorted(pg_service.stored_files())) == before


def test_structure_labelling_does_not_load_torch():
    """The API process labels during the upload, and must not load torch."""
    code = ("import sys\n"
            "from lasst.labeling import label_scene\n"
            "from lasst.testing.synthetic import make_room\n"
            "label_scene(make_room(seed=1))\n"
            "print('torch' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_auto_labelled_scan_stylised_and_served_as_obj_glb_ply(pg_service, worker_factory,
                                                               scan_files):
    import trimesh
    from plyfile import PlyData

    from lasst.scene import load_scene, read_obj_colors
    from lasst.scene.textured import srgb_to_linear

    mesh = scan_files["+y"]
    scene = _upload_auto(pg_service, mesh).json()
    worker_factory()
    r = pg_service.client.post("/jobs", json={
        "scene_id": scene["id"], "prompts": {"floor": "a wooden floor", "wall": "red brick"},
        "iterations": 10, "seed": 1, "options": dict(FAST_OPTIONS)})
    assert r.status_code == 202, r.text
    job = pg_service.wait_status(r.json()["id"], ("succeeded",), timeout=240)

    obj = pg_service.client.get(f"/jobs/{job['id']}/result.obj")
    glb = pg_service.client.get(f"/jobs/{job['id']}/result.glb")
    ply = pg_service.client.get(f"/jobs/{job['id']}/result.ply")
    assert obj.status_code == glb.status_code == ply.status_code == 200
    assert glb.headers["content-type"] == "model/gltf-binary" and glb.content[:4] == b"glTF"
    assert ply.content[:3] == b"ply"
    assert f'filename="{job["id"]}-result.glb"' in glb.headers["content-disposition"]
    d = pg_service.data_dir / "results" / job["id"]
    colors = read_obj_colors(d / "scene.obj")
    source = load_scene(mesh)

    # The exports hold the input's own vertices (y-up here), vertex for vertex (the GLB's node
    # carries the turn to glTF's y-up world, so they are read untransformed).
    tm = trimesh.load(d / "scene.glb", force="scene", process=False)
    tm = next(iter(tm.geometry.values()))
    assert len(tm.vertices) == scene["num_vertices"]
    assert np.allclose(tm.vertices, source.input_vertices(), atol=1e-5)
    lin = np.round(srgb_to_linear(np.clip(colors, 0, 1)) * 255)
    assert np.abs(tm.visual.vertex_colors[:, :3].astype(float) - lin).max() <= 1
    v = PlyData.read(str(d / "scene.ply"))["vertex"]
    assert np.allclose(np.stack([v["x"], v["y"], v["z"]], 1), source.input_vertices(), atol=1e-5)
    rgb = np.stack([v["red"], v["green"], v["blue"]], 1).astype(float)
    assert np.abs(rgb - np.round(colors * 255)).max() <= 1
    assert not np.allclose(colors, source.colors, atol=1 / 255)  # the result, not the input
