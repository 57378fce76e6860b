"""Engine-ready exports: scene.glb, scene.ply, the baked texture, and label -> stylize -> GLB."""

import json
from pathlib import Path

import numpy as np
import pytest

from lasst.cli import main
from lasst.scene import load_scene
from lasst.scene.export import (BAKED_FILE, bake_colors, check_formats, write_baked_glb,
                                write_result_files)
from lasst.scene.textured import sample_texture
from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb, write_scan_ply
from lasst.testing import save_tiny_clipseg


@pytest.fixture(scope="module")
def room():
    return make_scan_room(seed=4, noise=0.003)


def _trimesh(path):
    import trimesh

    return trimesh.load(str(path), force="mesh", process=False)


def test_glb_and_ply_keep_the_input_frame_vertices_and_colours(room, tmp_path):
    scene = load_scene(write_scan_glb(room, tmp_path / "in.glb"))
    rng = np.random.default_rng(0)
    colours = rng.uniform(0, 1, (scene.n_vertices, 3))
    files = write_result_files(tmp_path / "out", scene, colours, "glb,ply,obj")
    assert [p.name for p in files] == ["scene.glb", "scene.ply", "scene.obj"]
    glb = _trimesh(tmp_path / "out" / "scene.glb")
    assert len(glb.vertices) == scene.n_vertices
    assert np.abs(glb.vertices - room.in_frame("+y")).max() < 1e-5      # y-up, as it came
    assert np.array_equal(np.asarray(glb.faces), scene.faces)
    # COLOR_0 is linear light: decode it back to lasst's sRGB
    from lasst.scene.textured import linear_to_srgb

    back = linear_to_srgb(np.asarray(glb.visual.vertex_colors)[:, :3] / 255.0)
    assert np.abs(back - colours)[colours > 0.1].max() < 0.03
    ply = load_scene(tmp_path / "out" / "scene.ply")
    assert np.abs(ply.vertices - room.in_frame("+y")).max() < 1e-5
    assert np.abs(ply.colors - colours).max() <= 0.5 / 255 + 1e-6
    obj = load_scene(tmp_path / "out" / "scene.obj")
    assert np.abs(obj.vertices - room.in_frame("+y")).max() < 1e-5


def test_bake_on_the_inputs_uvs_reproduces_vertex_colours(room, tmp_path):
    scene = load_scene(write_scan_ply(room, tmp_path / "in.ply", up="+z"))
    colours = np.clip(room.colors[:, ::-1] * 0.8 + 0.1, 0, 1)      # something not the input's
    out = write_baked_glb(tmp_path / BAKED_FILE, scene, colours)
    mesh = _trimesh(out)
    assert len(mesh.vertices) == scene.n_vertices
    image = np.asarray(mesh.visual.material.baseColorTexture.convert("RGB"))
    assert image.shape[:2] == room.image.shape[:2]
    sampled = sample_texture(image, np.asarray(mesh.visual.uv))
    assert np.median(np.abs(sampled - colours)) < 0.01
    assert np.abs(sampled - colours).max() < 0.08


def test_bake_on_an_xatlas_atlas_without_uvs(room, tmp_path):
    from lasst.scene import Scene

    scene = Scene(vertices=room.vertices, faces=room.faces, colors=room.colors,
                  labels=np.zeros(len(room.vertices), dtype=np.int64), source="no uvs")
    out = write_baked_glb(tmp_path / BAKED_FILE, scene, room.colors, size=512)
    mesh = _trimesh(out)
    assert len(mesh.vertices) >= scene.n_vertices           # charts split vertices at seams
    image = np.asarray(mesh.visual.material.baseColorTexture.convert("RGB"))
    sampled = sample_texture(image, np.asarray(mesh.visual.uv))
    # every atlas vertex is a copy of an input vertex: find it by position (this scene is z-up,
    # so the file's node stands it upright in glTF's y-up world, where trimesh reads it)
    from scipy.spatial import cKDTree

    from lasst.scene.export import Y_UP_FROM_SCENE

    _, idx = cKDTree(room.vertices @ Y_UP_FROM_SCENE.T).query(np.asarray(mesh.vertices))
    same = np.abs(sampled - room.colors[idx]).max(axis=1)
    assert np.median(same) < 0.02


def test_bake_colors_blends_in_linear_light():
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    colours = np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0], [1, 1, 1.0]])
    image = bake_colors(uv, faces, colours, (8, 8))
    # texel column 4 (centre u = 4.5 / 8) holds 56 % of the light, not 56 % of the code value
    from lasst.scene.textured import linear_to_srgb

    expected = 255 * linear_to_srgb((np.arange(8) + 0.5) / 8)
    assert np.abs(image[:, :, 0].astype(float) - expected[None, :]).max() <= 1.0
    assert abs(int(image[4, 4, 0]) - 255 * 4.5 / 8) > 40


def test_formats_are_checked_and_nothing_half_written(room, tmp_path):
    assert check_formats("glb, PLY,glb") == ["glb", "ply"]
    with pytest.raises(ValueError, match="unknown output format 'fbx'"):
        check_formats("glb,fbx")
    scene = load_scene(write_scan_glb(room, tmp_path / "in.glb"))
    with pytest.raises(ValueError, match="colors must have shape"):
        write_result_files(tmp_path / "out", scene, np.zeros((3, 3)), ["glb"])
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_label_stylize_export_of_a_textured_glb(room, tmp_path, tiny_clip_dir):
    """The whole own-scan path: label the GLB, stylise with those labels, export GLB/PLY and a
    baked texture; the exported GLB opens with the input's vertex count and frame."""
    glb = write_scan_glb(room, tmp_path / "room.glb")
    seg = save_tiny_clipseg(tmp_path / "clipseg")
    labels = tmp_path / "labels.txt"
    assert main(["label", str(glb), "-o", str(labels), "--find", "sofa", "--segmenter", str(seg),
                 "--views", "4", "--device", "cpu", "--min-confidence", "0.99"]) == 0
    out = tmp_path / "out"
    assert main(["stylize", str(glb), "--labels", str(labels), "--prompt", "floor=wooden floor",
                 "--clip", str(tiny_clip_dir), "--iterations", "3", "--image-size", "64",
                 "--device", "cpu", "--formats", "glb,ply", "--bake-texture", "--quiet",
                 "-o", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["categories"][0]["name"] == "floor"
    # the run says its labels were predicted, and how (the label file's sidecar)
    predicted = report["labels_predicted"]
    assert predicted["predicted"] is True and predicted["labels_file"] == "labels.txt"
    assert predicted["objects"]["find"][0]["category"] == "sofa"
    assert predicted["structure"]["up_axis"]
    # the OBJ is in the input's frame too (the GLB was y-up; the run worked z-up)
    obj = load_scene(out / "scene.obj", labels=labels)
    assert np.abs(obj.vertices - room.in_frame("+y")).max() < 1e-4
    exported = _trimesh(out / "scene.glb")
    assert len(exported.vertices) == len(room.vertices)
    assert np.abs(exported.vertices - room.in_frame("+y")).max() < 1e-5
    assert len(_trimesh(out / BAKED_FILE).vertices) == len(room.vertices)
    stylised = load_scene(out / "scene.ply")
    original = load_scene(glb)
    floor = np.loadtxt(labels, dtype=np.int64) == 2
    changed = np.abs(stylised.colors - original.colors).max(axis=1) > 2 / 255
    assert not changed[~floor].any()                     # only the floor was restyled


def test_stylize_rejects_an_unknown_format_before_running(room, tmp_path, capsys, tiny_clip_dir):
    glb = write_scan_glb(room, tmp_path / "room.glb")
    rc = main(["stylize", str(glb), "--prompt", "floor=wood", "--clip", str(tiny_clip_dir),
               "--formats", "fbx", "-o", str(tmp_path / "out")])
    assert rc == 2
    assert "unknown output format 'fbx'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# --- the one GLB writer ---------------------------------------------------------------------

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"


def _read_back(data):
    """The GLB through trimesh (an independent reader): untransformed geometry, the node's
    matrix, linear colours in [0, 1] and the ``_LABEL`` attribute."""
    import trimesh

    loaded = trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", force="scene",
                          process=False)
    (name, geom), = loaded.geometry.items()
    node = loaded.graph.geometry_nodes[name][0]
    matrix, _ = loaded.graph[node]
    return geom, np.asarray(matrix)


def _accessor(data, name):
    from lasst.scene.export import parse_glb

    doc, binary = parse_glb(data)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"][name]]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5126: "<f4", 5123: "<u2"}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    flat = np.frombuffer(binary, dtype, acc["count"] * width, view["byteOffset"])
    return acc, flat.reshape(acc["count"], width)


def test_glb_round_trip_of_a_phone_scan(room):
    from lasst.scene.export import JSON_BLOCK, LABEL_ATTRIBUTE, glb_bytes, parse_glb
    from lasst.scene.textured import linear_to_srgb, srgb_to_linear

    rng = np.random.default_rng(3)
    colours = rng.uniform(0, 1, (len(room.vertices), 3))
    colours[:10] = [0.0, 0.02, 0.04]   # dark tones: 8 linear bits would band them
    turn = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    data = glb_bytes(room.vertices, room.faces, colours, labels=room.labels, to_y_up=turn)
    geom, matrix = _read_back(data)
    assert np.abs(np.asarray(geom.vertices) - room.vertices).max() < 1e-5
    assert np.array_equal(np.asarray(geom.faces), room.faces)
    assert np.allclose(matrix[:3, :3], turn) and np.allclose(matrix[:3, 3], 0)
    assert np.array_equal(np.asarray(geom.vertex_attributes[LABEL_ATTRIBUTE]).ravel(), room.labels)
    # COLOR_0 is linear light, 16 bits: decoded back to sRGB within a fraction of a code value
    acc, rgba = _accessor(data, "COLOR_0")
    assert acc["normalized"] and acc["type"] == "VEC4" and (rgba[:, 3] == 65535).all()
    linear = rgba[:, :3] / 65535.0
    assert np.abs(linear - srgb_to_linear(colours)).max() <= 0.5 / 65535 + 1e-9
    assert np.abs(linear_to_srgb(linear) - colours).max() < 0.1 / 255
    doc, binary = parse_glb(data)
    jlen = int.from_bytes(data[12:16], "little")
    assert jlen % JSON_BLOCK == 0
    assert all(v["byteOffset"] % 4 == 0 for v in doc["bufferViews"])
    pos = doc["accessors"][0]
    assert np.allclose(pos["min"], room.vertices.min(axis=0), atol=1e-6)
    assert np.allclose(pos["max"], room.vertices.max(axis=0), atol=1e-6)


def test_glbs_of_one_room_have_one_length_and_one_json(room, tmp_path):
    """What keeps the study blind: a room's GLBs differ only in their colour bytes, and rooms
    whose bounds print to different lengths still give one JSON length."""
    from lasst.scene.export import parse_glb, scene_glb_bytes

    scene = load_scene(write_scan_glb(room, tmp_path / "in.glb"))
    rng = np.random.default_rng(0)
    a = scene_glb_bytes(scene, rng.uniform(0, 1, (scene.n_vertices, 3)), labels=False)
    b = scene_glb_bytes(scene, np.full((scene.n_vertices, 3), 0.5), labels=False)
    assert len(a) == len(b) and a != b
    assert parse_glb(a)[0] == parse_glb(b)[0] and a[:a.index(b"BIN")] == b[:b.index(b"BIN")]
    from lasst.scene.export import glb_bytes

    short = glb_bytes(room.vertices.round(1), room.faces, room.colors)
    long = glb_bytes(room.vertices + 0.123456789, room.faces, room.colors)
    assert len(short) == len(long)


@pytest.mark.parametrize("change,message", [
    (dict(vertices=np.zeros((4, 2))), r"vertices must have shape \(n, 3\)"),
    (dict(vertices=np.zeros((0, 3))), r"vertices must have shape \(n, 3\) with n > 0"),
    (dict(faces=np.zeros((2, 4), dtype=int)), r"faces must have shape \(m, 3\)"),
    (dict(faces=np.zeros((0, 3), dtype=int)), r"with m > 0"),
    (dict(faces=np.array([[0, 1, 4]])), r"face indices must lie in 0..3, got range 0..4"),
    (dict(faces=np.array([[0, 1, -1]])), r"face indices must lie in 0..3"),
    (dict(faces=np.array([[0.0, 1.0, 2.0]])), r"faces must hold integer vertex indices"),
    (dict(vertices=np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0], [1, 1, 0]])), "finite"),
    (dict(colors=np.zeros((3, 3))), r"colors must have shape \(4, 3\), got \(3, 3\)"),
    (dict(colors=np.full((4, 3), np.inf)), "colors must be finite"),
    (dict(labels=np.zeros(5, dtype=int)), r"labels must be \(4,\) integers"),
    (dict(labels=np.zeros(4)), r"labels must be \(4,\) integers"),
    (dict(labels=np.array([0, 1, -2, 3])), r"labels must lie in 0..16777215, got -2..3"),
    (dict(to_y_up=np.diag([1.0, 2.0, 1.0])), "to_y_up must be a"),
    (dict(uv=np.zeros((4, 2))), "uv and texture_png go together"),
    (dict(uv=np.zeros((3, 2)), texture_png=b"png"), r"uv must be finite with shape \(4, 2\)"),
])
def test_glb_bad_input_is_one_sentence(change, message):
    from lasst.scene.export import glb_bytes

    args = dict(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]),
                faces=np.array([[0, 1, 2], [1, 3, 2]]), colors=np.full((4, 3), 0.5))
    args.update(change)
    with pytest.raises(ValueError, match=message):
        glb_bytes(args.pop("vertices"), args.pop("faces"), args.pop("colors"), **args)


def test_real_scan_glb_keeps_every_vertex_label_and_colour():
    """scene0470_00 (67k vertices, small categories such as bag with 251 vertices): the GLB the
    viewers get holds it vertex for vertex, upright in glTF's y-up world."""
    if not (SCANS / "scene0470_00").is_dir():
        pytest.skip(f"the real ScanNet scans are not at {SCANS} (they live in ../shared/scans "
                    "beside the repository)")
    from lasst.scene.export import LABEL_ATTRIBUTE, Y_UP_FROM_SCENE, scene_glb_bytes
    from lasst.scene.textured import srgb_to_linear

    d = SCANS / "scene0470_00"
    scene = load_scene(d / "scene0470_00_vh_clean_2.ply",
                       labels=d / "scene0470_00_vh_clean_2.labels.ply")
    data = scene_glb_bytes(scene)
    geom, matrix = _read_back(data)
    assert len(geom.vertices) == scene.n_vertices == 67465
    assert np.abs(np.asarray(geom.vertices) - scene.vertices).max() < 1e-5
    assert np.array_equal(np.asarray(geom.faces), scene.faces)
    assert np.allclose(matrix[:3, :3], Y_UP_FROM_SCENE)
    labels = np.asarray(geom.vertex_attributes[LABEL_ATTRIBUTE]).ravel().astype(np.int64)
    assert np.array_equal(labels, scene.labels)
    assert (labels == 37).sum() == 251                              # the bag survives
    world = np.asarray(geom.vertices) @ matrix[:3, :3].T
    floor = labels == 2
    assert np.median(world[floor, 1]) < np.percentile(world[~floor, 1], 10)   # floor at the bottom
    _, rgba = _accessor(data, "COLOR_0")
    assert np.abs(rgba[:, :3] / 65535.0 - srgb_to_linear(scene.colors)).max() < 1e-4
