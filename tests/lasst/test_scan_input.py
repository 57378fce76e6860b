"""Textured scans in: GLB/glTF, OBJ+MTL, PLY+TextureFile; colours, transforms, up axis, densify."""

import json

import numpy as np
import pytest

from lasst.gravity import detect_up_axis, rotation_to_z_up
from lasst.scene import SceneError, load_scene
from lasst.scene.textured import linear_to_srgb, sample_texture, srgb_to_linear
from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb, write_scan_obj, write_scan_ply


@pytest.fixture(scope="module")
def room():
    return make_scan_room(seed=3, noise=0.004)


def test_srgb_round_trip_and_midpoint():
    x = np.linspace(0, 1, 101)
    assert np.allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-9)
    # half-way between a black and a white texel is half the light, not half the code value
    image = np.array([[[0, 0, 0], [255, 255, 255]]], dtype=np.uint8)
    mid = sample_texture(image, np.array([[0.5, 0.5]]))
    assert mid[0, 0] == pytest.approx(float(linear_to_srgb(0.5)), abs=1e-5)
    assert mid[0, 0] > 0.7  # a plain blend of code values would give 0.5


def test_bilinear_sampling_hits_texel_centres_and_orientation():
    image = np.zeros((2, 2, 3), dtype=np.uint8)
    image[0, 0] = (255, 0, 0)   # top-left
    image[1, 1] = (0, 0, 255)   # bottom-right
    uv = np.array([[0.25, 0.75], [0.75, 0.25], [0.25, 0.25]])  # v = 0 is the bottom row
    c = sample_texture(image, uv)
    assert np.allclose(c[0], (1, 0, 0), atol=1e-6)
    assert np.allclose(c[1], (0, 0, 1), atol=1e-6)
    assert np.allclose(c[2], 0, atol=1e-6)


@pytest.mark.parametrize("kind,up", [("glb", "+y"), ("obj", "+y"), ("obj", "+z"),
                                     ("ply", "+z"), ("ply", "+y")])
def test_textured_layouts_load_in_file_order_z_up(room, tmp_path, kind, up):
    writer = {"glb": write_scan_glb, "obj": write_scan_obj, "ply": write_scan_ply}[kind]
    path = writer(room, tmp_path / f"room.{kind}", up=up, textured=True)
    scene = load_scene(path)
    assert scene.n_vertices == len(room.vertices)
    assert np.abs(scene.vertices - room.vertices).max() < 1e-5      # turned to z-up
    assert np.abs(scene.colors - room.colors).max() < 1e-4          # sampled from the texture
    assert scene.frame.up == up
    assert scene.frame.how == ("glTF convention" if kind == "glb" else "geometry")
    assert np.abs(scene.input_vertices() - room.in_frame(up)).max() < 1e-5
    assert scene.texture is not None and scene.texture.image.shape == room.image.shape
    assert (scene.labels == 0).all()
    assert any("lasst label" in w for w in scene.warnings)


def test_glb_merges_meshes_with_their_node_transforms(room, tmp_path):
    import trimesh

    path = write_scan_glb(room, tmp_path / "room.glb")
    raw = trimesh.load(str(path), force="scene", process=False)
    assert len(raw.geometry) == len(room.parts)
    # furniture is stored at its own origin: without the node transforms it would sit elsewhere
    bed = raw.geometry["bed"]
    assert np.abs(bed.vertices.min(axis=0)).max() < 1e-6
    scene = load_scene(path)
    sl = slice(room.parts[6].start, room.parts[6].stop)
    assert room.parts[6].name == "bed"
    assert np.abs(scene.vertices[sl] - room.vertices[sl]).max() < 1e-5


def test_vertex_coloured_glb_colour_is_linear_in_the_file(room, tmp_path):
    path = write_scan_glb(room, tmp_path / "vc.glb", textured=False)
    scene = load_scene(path)
    assert scene.texture is None
    # 8-bit linear storage loses precision in the darks only
    assert np.abs(scene.colors - room.colors).max() < 0.02


def test_up_override_and_plain_layouts(room, tmp_path):
    path = write_scan_obj(room, tmp_path / "vc.obj", up="+y", textured=False)
    plain = load_scene(path)
    assert plain.frame is None                                   # dataset layouts stay as they are
    assert np.abs(plain.vertices - room.in_frame("+y")).max() < 1e-6
    turned = load_scene(path, up="y")
    assert turned.frame.how == "given"
    assert np.abs(turned.vertices - room.vertices).max() < 1e-6
    auto = load_scene(path, up="auto")
    assert auto.frame.up == "+y" and auto.frame.how == "geometry"
    with pytest.raises(ValueError, match="up axis must be one of"):
        load_scene(path, up="sideways")


@pytest.mark.parametrize("up", ["+x", "-x", "+y", "-y", "+z", "-z"])
def test_up_axis_detection_every_direction(room, up):
    verts = room.in_frame(up)
    assert detect_up_axis(verts, room.faces).axis == up
    m = rotation_to_z_up(up)
    assert np.allclose(m @ m.T, np.eye(3)) and np.isclose(np.linalg.det(m), 1.0)


def test_densify_samples_the_texture_at_new_vertices(tmp_path):
    room = make_scan_room(seed=1, step=1.0)
    path = write_scan_glb(room, tmp_path / "coarse.glb")
    coarse = load_scene(path)
    fine = load_scene(path, densify=0.3)
    assert fine.n_vertices > 3 * coarse.n_vertices
    edges = fine.input_vertices()[fine.faces]
    longest = np.linalg.norm(edges - np.roll(edges, 1, axis=1), axis=2).max()
    assert longest <= 0.3 + 1e-9
    # new vertices carry the texture's checker, which the coarse vertices cannot hold
    assert fine.colors.std(axis=0).sum() > coarse.colors.std(axis=0).sum() * 0.9
    again = load_scene(path, densify=0.3)
    assert np.array_equal(again.vertices, fine.vertices)        # deterministic: labels still fit
    with pytest.raises(SceneError, match="positive edge"):
        load_scene(path, densify=0)


def test_densify_needs_a_texture(room, tmp_path):
    path = write_scan_ply(room, tmp_path / "vc.ply", textured=False)
    with pytest.raises(SceneError, match="has none"):
        load_scene(path, densify=0.1)


def test_labels_file_applies_to_a_textured_scan(room, tmp_path):
    path = write_scan_glb(room, tmp_path / "room.glb")
    labels = tmp_path / "labels.txt"
    labels.write_text("\n".join(map(str, room.labels)) + "\n")
    scene = load_scene(path, labels=labels)
    assert np.array_equal(scene.labels, room.labels)
    labels.write_text("1\n2\n")
    with pytest.raises(SceneError, match="2 labels but the mesh has"):
        load_scene(path, labels=labels)


# ---- bad input: one sentence ---------------------------------------------------------------


def test_missing_texture_beside_obj(room, tmp_path):
    path = write_scan_obj(room, tmp_path / "room.obj", up="+y")
    (tmp_path / "room.png").unlink()
    with pytest.raises(SceneError, match=r"room.mtl names the texture room.png, which is missing"):
        load_scene(path)
    path.with_suffix(".mtl").unlink()
    with pytest.raises(SceneError, match="names the material file room.mtl, which is missing"):
        load_scene(path)


def test_missing_texture_beside_ply(room, tmp_path):
    path = write_scan_ply(room, tmp_path / "room.ply")
    (tmp_path / "room.png").unlink()
    with pytest.raises(SceneError, match="names the texture room.png, which is missing"):
        load_scene(path)


def _glb(document: dict) -> bytes:
    """A GLB container holding only a JSON chunk."""
    import struct

    body = json.dumps(document).encode()
    body += b" " * (-len(body) % 4)
    return (b"glTF" + struct.pack("<II", 2, 12 + 8 + len(body))
            + struct.pack("<I", len(body)) + b"JSON" + body)


def test_glb_without_geometry(tmp_path):
    path = tmp_path / "empty.glb"
    path.write_bytes(_glb({"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
                           "nodes": [{"name": "empty"}]}))
    with pytest.raises(SceneError, match="holds no triangle mesh"):
        load_scene(path)


def test_glb_points_only_and_mesh_without_faces(tmp_path):
    import trimesh

    cloud = tmp_path / "cloud.glb"
    cloud.write_bytes(trimesh.Scene(trimesh.PointCloud(np.random.rand(20, 3))).export(file_type="glb"))
    with pytest.raises(SceneError, match="has 20 vertices but no faces"):
        load_scene(cloud)
    obj = tmp_path / "nofaces.obj"
    obj.write_text("mtllib nofaces.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n")
    (tmp_path / "nofaces.mtl").write_text("newmtl a\nKd 1 1 1\n")
    with pytest.raises(SceneError, match="has 3 vertices but no faces"):
        load_scene(obj)


def test_corrupt_glb(tmp_path):
    path = tmp_path / "bad.glb"
    path.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(SceneError, match="not a readable mesh"):
        load_scene(path)


def test_gltf_with_its_buffers_beside_it(room, tmp_path):
    import trimesh

    glb = write_scan_glb(room, tmp_path / "room.glb")
    files = trimesh.load(str(glb), force="scene", process=False).export(file_type="gltf")
    for name, data in files.items():
        (tmp_path / "gltf" / name).parent.mkdir(exist_ok=True)
        (tmp_path / "gltf" / name).write_bytes(data)
    scene = load_scene(tmp_path / "gltf" / "model.gltf")
    assert scene.n_vertices == len(room.vertices)
    assert np.abs(scene.vertices - room.vertices).max() < 1e-5
    assert np.abs(scene.colors - room.colors).max() < 1e-4
    assert load_scene(tmp_path / "gltf").n_vertices == len(room.vertices)   # the directory
