import os
import time

import numpy as np
import pytest

from lasst.scene import (
    NO_COLOUR_WARNING,
    Scene,
    SceneError,
    load_labels,
    load_scene,
    read_obj,
    read_obj_colors,
    write_obj,
)
from lasst.testing.synthetic import (
    make_room,
    write_authors_layout,
    write_obj_with_labels,
    write_ply,
    write_scannet_pair,
    write_scenenn,
    write_single_ply,
)


@pytest.fixture(scope="module")
def room():
    return make_room(seed=5)


@pytest.fixture(scope="module")
def scannet(room, tmp_path_factory):
    d = tmp_path_factory.mktemp("scannet")
    return write_scannet_pair(room, d)


def assert_same(scene, room, colours=True, labels=True):
    assert isinstance(scene, Scene)
    assert scene.vertices.dtype == np.float64 and scene.faces.dtype == np.int64
    assert scene.colors.dtype == np.float32 and scene.labels.dtype == np.int64
    assert np.array_equal(scene.vertices, room.vertices)
    assert np.array_equal(scene.faces, room.faces)
    if colours:
        assert np.array_equal(scene.colors, room.colors)
    if labels:
        assert np.array_equal(scene.labels, room.labels)


def _xyz(v):
    return [("x", "float", v[:, 0]), ("y", "float", v[:, 1]), ("z", "float", v[:, 2])]


# ------------------------------------------------------------------ layouts round-trip


def test_scannet_pair_labels_found_beside(room, scannet):
    mesh, _ = scannet
    scene = load_scene(mesh)
    assert_same(scene, room)
    assert scene.has_colors and scene.warnings == ()
    assert scene.source == str(mesh)


def test_scannet_pair_labels_given(room, scannet, tmp_path):
    mesh, labels = scannet
    assert_same(load_scene(mesh, labels=labels), room)
    # labels given explicitly from somewhere else (no sibling)
    lone = tmp_path / "mesh_vh_clean_2.ply"
    lone.write_bytes(mesh.read_bytes())
    assert_same(load_scene(str(lone), labels=str(labels)), room)


def test_scannet_directory(room, scannet):
    mesh, _ = scannet
    assert_same(load_scene(mesh.parent), room)


def test_scannet_mesh_alone_is_unlabelled_with_warning(room, scannet, tmp_path):
    lone = tmp_path / "x_vh_clean_2.ply"
    lone.write_bytes(scannet[0].read_bytes())
    scene = load_scene(lone)
    assert_same(scene, room, labels=False)
    assert not scene.labels.any() and scene.categories() == {}
    assert any("unlabelled" in w for w in scene.warnings)


def test_authors_layout(room, tmp_path):
    verts, labels = write_authors_layout(room, tmp_path, name="scene0001_00")
    assert "element face" not in verts.read_bytes().split(b"end_header")[0].decode()
    assert_same(load_scene(verts), room)
    assert_same(load_scene(verts, labels=labels), room)


def test_authors_layout_other_stem(room, tmp_path):
    # vertex-only file named differently from the .labels.ply that supplies the faces
    verts, labels = write_authors_layout(room, tmp_path, name="scene0001_00")
    os.replace(verts, tmp_path / "scene0001_00_colored.ply")
    os.replace(labels, tmp_path / "scene0001_00_vh_clean_2.labels.ply")
    assert_same(load_scene(tmp_path / "scene0001_00_colored.ply"), room)


def test_authors_layout_with_predicted_labels(room, tmp_path):
    verts, _ = write_authors_layout(room, tmp_path, name="s")
    predicted = (room.labels * 0 + 2) * (room.labels > 1)
    txt = tmp_path / "pred.txt"
    txt.write_text("\n".join(map(str, predicted)) + "\n")
    scene = load_scene(verts, labels=txt)
    assert_same(scene, room, labels=False)
    assert np.array_equal(scene.labels, predicted)


@pytest.mark.parametrize("prop", ["label", "semantic", "category_id", "objectId"])
def test_single_ply_label_properties(room, tmp_path, prop):
    assert_same(load_scene(write_single_ply(room, tmp_path / "s.ply", label_property=prop)), room)


def test_single_ply_ascii_and_float_colours(room, tmp_path):
    assert_same(load_scene(write_single_ply(room, tmp_path / "a.ply", binary=False)), room)
    assert_same(load_scene(write_single_ply(room, tmp_path / "f.ply", float_colours=True)), room)


def test_ply_float_colours_0_255(room, tmp_path):
    c = room.colors.astype(np.float64) * 255
    fields = _xyz(room.vertices) + [("red", "float", c[:, 0]), ("green", "float", c[:, 1]),
                                    ("blue", "float", c[:, 2]), ("label", "int", room.labels)]
    scene = load_scene(write_ply(tmp_path / "c.ply", fields, room.faces))
    assert np.allclose(scene.colors, room.colors, atol=1e-6)


def test_ply_polygons_are_fan_triangulated(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    header = (
        "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = "".join(f"{a} {b} {c}\n" for a, b, c in v) + "4 0 1 2 3\n3 0 1 4\n"
    p = tmp_path / "quad.ply"
    p.write_text(header + body)
    scene = load_scene(p)
    assert scene.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4]]
    # same thing in binary with mixed list lengths (plyfile's slow path)
    fdt = [("vertex_indices", "O")]
    from plyfile import PlyData, PlyElement

    faces = np.empty(2, dtype=fdt)
    faces["vertex_indices"] = [np.array([0, 1, 2, 3], np.int32), np.array([0, 1, 4], np.int32)]
    vert = np.array([tuple(r) for r in v], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    q = tmp_path / "quad_bin.ply"
    PlyData([PlyElement.describe(vert, "vertex"), PlyElement.describe(faces, "face")],
            byte_order="<").write(str(q))
    assert load_scene(q).faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4]]


@pytest.mark.parametrize("fmt", ["txt", "npy"])
def test_obj_with_label_file(room, tmp_path, fmt):
    obj, labels = write_obj_with_labels(room, tmp_path, label_format=fmt)
    assert_same(load_scene(obj), room)  # found beside
    assert_same(load_scene(obj, labels=labels), room)


def test_obj_plain_vertices_without_colours(room, tmp_path):
    obj, labels = write_obj_with_labels(room, tmp_path, colours=False)
    scene = load_scene(obj, labels=labels)
    assert_same(scene, room, colours=False)
    assert not scene.has_colors
    assert np.all(scene.colors == 0.5)
    assert NO_COLOUR_WARNING in scene.warnings


def test_obj_face_syntax_polygons_and_relative_indices(tmp_path):
    text = (
        "# a comment\nmtllib x.mtl\no thing\n"
        "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\n"
        "vt 0 0\nvn 0 0 1\ng group\nusemtl m\ns off\n"
        "f 1/1/1 2/1/1 3/1/1 4/1/1\n"
        "v 0 0 1 0.5 0.5 0.5\n"
        "f 1//1 2//1 -1//1\n"
        "f -5 -4 -3\n"
        "l 1 2\n"
    )
    p = tmp_path / "poly.obj"
    p.write_text(text)
    labels = tmp_path / "poly.txt"
    labels.write_text("1\n2\n2\n2\n0\n")
    scene = load_scene(p, labels=labels)
    assert scene.faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 4], [0, 1, 2]]
    assert scene.colors[1].tolist() == [0.0, 1.0, 0.0]
    assert scene.categories() == {1: 1, 2: 3}


@pytest.mark.parametrize("match_by", ["id", "colour"])
def test_scenenn(room, tmp_path, match_by):
    ply, xml = write_scenenn(room, tmp_path, match_by=match_by)
    assert 'nyu_class="' in xml.read_text()
    scene = load_scene(ply)  # .xml found beside
    assert_same(scene, room, colours=(match_by == "id"))
    assert_same(load_scene(ply, labels=xml), room, colours=(match_by == "id"))


def test_scenenn_hand_written_xml(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    fields = _xyz(v) + [("red", "uchar", np.full(4, 9, np.uint8)), ("green", "uchar", np.zeros(4, np.uint8)),
                        ("blue", "uchar", np.zeros(4, np.uint8)),
                        ("label", "uint", np.array([7, 7, 12, 99], np.uint32))]
    ply = write_ply(tmp_path / "011.ply", fields, np.array([[0, 1, 2], [0, 1, 3]]))
    (tmp_path / "011.xml").write_text(
        '<?xml version="1.0"?>\n<annotation>\n'
        '  <label id="7" color="10 20 30" text="fridge" nyu_class="refrigerator" aabbox="0 0 0 1 1 1"/>\n'
        '  <label id="12" color="40 50 60" text="stuff" nyu_class="otherprop"/>\n'
        '  <label id="13" color="1 2 3" text="thing" nyu_class="spaceship"/>\n'
        "</annotation>\n"
    )
    scene = load_scene(ply)
    assert scene.labels.tolist() == [24, 24, 40, 0]
    joined = " ".join(scene.warnings)
    assert "spaceship" in joined and "99" in joined


def test_predicted_labels_text_file(room, scannet, tmp_path):
    mesh, _ = scannet
    pred = np.random.default_rng(0).integers(0, 41, room.n_vertices)
    p = tmp_path / "predicted.txt"
    p.write_text("\n".join(map(str, pred)) + "\n")
    scene = load_scene(mesh, labels=p)
    assert np.array_equal(scene.labels, pred)
    assert np.array_equal(load_labels(p, room.n_vertices), pred)
    npy = tmp_path / "predicted.npy"
    np.save(npy, pred.astype(np.int32).reshape(-1, 1))
    assert np.array_equal(load_scene(mesh, labels=npy).labels, pred)


def test_ply_without_colours_gets_grey(room, tmp_path):
    p = write_single_ply(room, tmp_path / "nc.ply", colours=False)
    scene = load_scene(p)
    assert not scene.has_colors and np.all(scene.colors == 0.5)
    assert NO_COLOUR_WARNING in scene.warnings
    assert np.array_equal(scene.labels, room.labels)


def test_labels_ply_as_scene_warns(room, scannet):
    scene = load_scene(scannet[1])
    assert np.array_equal(scene.labels, room.labels)
    assert any("palette" in w for w in scene.warnings)


def test_scene_categories_and_repr(room):
    cats = room.categories()
    assert sum(cats.values()) == int((room.labels != 0).sum())
    assert "Scene(n_vertices=" in repr(room)


# ------------------------------------------------------------------ bad input


def _fails(path, *, labels=None, match=()):
    with pytest.raises(SceneError) as info:
        load_scene(path, labels=labels)
    msg = str(info.value)
    assert "\n" not in msg and msg
    for m in (match if isinstance(match, tuple) else (match,)):
        assert m.lower() in msg.lower(), msg
    return msg


def test_scene_error_is_value_error():
    assert issubclass(SceneError, ValueError)


def test_missing_files(tmp_path, scannet):
    _fails(tmp_path / "nope.ply", match=("not found", "nope.ply"))
    _fails(scannet[0], labels=tmp_path / "nope.txt", match=("not found", "nope.txt"))


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.999, "header"])
def test_truncated_ply(scannet, tmp_path, keep):
    raw = scannet[0].read_bytes()
    cut = raw.index(b"end_header") - 20 if keep == "header" else int(len(raw) * keep)
    p = tmp_path / "cut_vh_clean_2.ply"
    p.write_bytes(raw[:cut])
    _fails(p, match=("cut_vh_clean_2.ply", "truncated or corrupt"))


@pytest.mark.parametrize(
    "old, new",
    [
        (b"property float x", b"property flot x"),
        (b"format binary_little_endian 1.0", b"format binary_sideways 1.0"),
        (b"element face", b"element face twelve"),
    ],
)
def test_corrupt_ply_header(scannet, tmp_path, old, new):
    p = tmp_path / "bad.ply"
    p.write_bytes(scannet[0].read_bytes().replace(old, new, 1))
    _fails(p, match="bad.ply")


def test_ply_header_without_vertices(scannet, tmp_path):
    p = tmp_path / "novert.ply"
    p.write_bytes(scannet[0].read_bytes().replace(b"element vertex", b"element vertx", 1))
    _fails(p, match="vertex")


def test_ply_huge_count_in_header(tmp_path):
    p = tmp_path / "huge.ply"
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999999\n"
                  b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 64)
    _fails(p, match="truncated or corrupt")


def test_random_bytes_and_text_files(tmp_path):
    p = tmp_path / "noise.ply"
    p.write_bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    _fails(p, match="not a PLY")
    t = tmp_path / "notes.txt"
    t.write_text("shopping list\neggs\nmilk\n")
    _fails(t, match="not a mesh")
    o = tmp_path / "notes.obj"
    o.write_text("shopping list\neggs\nmilk\n")
    _fails(o, match="not a mesh")
    b = tmp_path / "image.png"
    b.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)
    _fails(b, match="not a mesh")
    e = tmp_path / "empty.ply"
    e.write_bytes(b"")
    _fails(e, match="empty")


def test_ply_without_faces(room, tmp_path):
    p = write_ply(tmp_path / "points.ply", _xyz(room.vertices), None)
    _fails(p, match=("no faces", "points.ply"))


def test_obj_without_faces(tmp_path):
    p = tmp_path / "pts.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    _fails(p, match="no faces")


def test_label_count_mismatch_says_both_numbers(room, tmp_path):
    obj, labels = write_obj_with_labels(room, tmp_path)
    labels.write_text("\n".join(["1"] * (room.n_vertices - 3)) + "\n")
    _fails(obj, match=(str(room.n_vertices - 3), str(room.n_vertices)))
    np.save(tmp_path / "short.npy", np.ones(10, np.int64))
    _fails(obj, labels=tmp_path / "short.npy", match=("10", str(room.n_vertices)))


def test_companion_labels_ply_with_other_vertex_count(room, tmp_path):
    mesh, _ = write_scannet_pair(room, tmp_path / "a")
    _, other = write_scannet_pair(make_room(seed=9), tmp_path / "b")
    os.replace(other, tmp_path / "a" / other.name)
    n_other = make_room(seed=9).n_vertices
    _fails(mesh, match=(str(n_other), str(room.n_vertices)))


@pytest.mark.parametrize("bad", [41, -1, 255])
def test_labels_outside_nyu40(room, scannet, tmp_path, bad):
    lab = room.labels.copy()
    lab[3] = bad
    p = tmp_path / "bad.txt"
    p.write_text("\n".join(map(str, lab)))
    _fails(scannet[0], labels=p, match=(str(bad), "0-40"))


def test_ply_label_property_outside_nyu40(room, tmp_path):
    # e.g. a ScanNet-style objectId holding instance ids rather than NYU40 ids
    fields = _xyz(room.vertices) + [("objectId", "int", room.labels + 100)]
    p = write_ply(tmp_path / "inst.ply", fields, room.faces)
    _fails(p, match=("outside the NYU40", "inst.ply"))


def test_non_integer_labels(room, scannet, tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("1\n2\nchair\n" + "1\n" * (room.n_vertices - 3))
    _fails(scannet[0], labels=p, match=("'chair'", "not an integer"))


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_coordinates_obj(tmp_path, value):
    p = tmp_path / "nan.obj"
    p.write_text(f"v 0 0 0\nv {value} 0 0\nv 0 1 0\nf 1 2 3\n")
    _fails(p, match=("NaN or infinite", "vertex 1"))


def test_non_finite_coordinates_ply(room, tmp_path):
    v = room.vertices.copy()
    v[17, 2] = np.nan
    p = write_ply(tmp_path / "nan.ply", _xyz(v), room.faces)
    _fails(p, match=("NaN or infinite", "vertex 17"))


def test_face_index_out_of_range_obj(tmp_path):
    p = tmp_path / "oob.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 7\n")
    _fails(p, match=("face 2", "7", "3 vertices"))
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")
    _fails(p, match="index 0")


def test_face_index_out_of_range_ply(room, tmp_path):
    f = room.faces.copy()
    f[11, 2] = room.n_vertices + 5
    p = write_ply(tmp_path / "oob.ply", _xyz(room.vertices), f)
    _fails(p, match=("face 11", str(room.n_vertices + 5), f"{room.n_vertices} vertices"))
    f[11, 2] = -2
    p = write_ply(tmp_path / "neg.ply", _xyz(room.vertices), f)
    _fails(p, match=("face 11", "-2"))


def test_empty_mesh(tmp_path):
    z = np.zeros(0)
    p = write_ply(tmp_path / "empty.ply", _xyz(np.zeros((0, 3))), np.zeros((0, 3), np.int64))
    _fails(p, match="empty")
    q = write_ply(tmp_path / "nofaces.ply", [("x", "float", z), ("y", "float", z), ("z", "float", z)], None)
    _fails(q, match="empty")


def test_bad_scenenn_xml(room, tmp_path):
    ply, xml = write_scenenn(room, tmp_path)
    xml.write_text("<annotation><label id='1' ")
    _fails(ply, match=("xml", "not a readable"))
    xml.write_text("<annotation></annotation>")
    _fails(ply, match="no <label>")


def test_scene_constructor_validates(room):
    with pytest.raises(SceneError, match="shape"):
        Scene(room.vertices[:, :2], room.faces, room.colors, room.labels)
    with pytest.raises(SceneError, match="labels"):
        Scene(room.vertices, room.faces, room.colors, room.labels[:-1])
    with pytest.raises(SceneError, match=r"\[0, 1\]"):
        Scene(room.vertices, room.faces, room.colors * 3, room.labels)
    s = Scene(room.vertices.astype(np.float32), room.faces.astype(np.int32), room.colors, room.labels.astype(np.uint8))
    assert s.vertices.dtype == np.float64 and s.faces.dtype == np.int64 and s.labels.dtype == np.int64
    with pytest.raises(Exception):
        s.colors = None  # frozen


def test_replace_revalidates(room):
    import dataclasses

    with pytest.raises(SceneError, match="labels"):
        dataclasses.replace(room, labels=room.labels[:10])


def test_load_labels(room, scannet, tmp_path):
    assert np.array_equal(load_labels(scannet[1], room.n_vertices), room.labels)
    with pytest.raises(SceneError, match="vertices"):
        load_labels(scannet[1], room.n_vertices + 1)
    with pytest.raises(SceneError, match="not found"):
        load_labels(tmp_path / "missing.txt", 3)
    x = tmp_path / "a.xml"
    x.write_text("<annotation/>")
    with pytest.raises(SceneError, match="SceneNN"):
        load_labels(x, 3)


def test_directory_with_several_meshes(room, tmp_path):
    write_single_ply(room, tmp_path / "one.ply")
    write_single_ply(room, tmp_path / "two.ply")
    _fails(tmp_path, match=("several meshes", "one.ply"))
    sub = tmp_path / "sub"
    sub.mkdir()
    _fails(sub, match="no .ply")


def test_binary_and_unreadable_label_files(room, scannet, tmp_path):
    b = tmp_path / "labels.bin"
    b.write_bytes(bytes(range(256)) * 4)
    _fails(scannet[0], labels=b, match="not a text label file")
    n = tmp_path / "labels.npy"
    n.write_bytes(b"definitely not numpy")
    _fails(scannet[0], labels=n, match="not a readable .npy")
    np.save(n, np.full(room.n_vertices, 1.5))
    _fails(scannet[0], labels=n, match="integers")


# ------------------------------------------------------------------ OBJ writer / reader


def test_write_read_obj_round_trip_exact(room, tmp_path):
    p = tmp_path / "out" / "scene.obj"
    write_obj(p, room.vertices, room.faces, room.colors)
    v, f, c = read_obj(p)
    assert np.array_equal(v, room.vertices)
    assert np.array_equal(f, room.faces)
    assert np.array_equal(c, room.colors) and c.dtype == np.float32
    assert np.array_equal(read_obj_colors(p), room.colors)
    lines = p.read_text().splitlines()
    assert lines[1].startswith("v ") and len(lines[1].split()) == 7
    assert lines[-1].startswith("f ") and int(lines[-1].split()[1]) >= 1  # 1-based
    assert sorted(os.listdir(p.parent)) == ["scene.obj"]  # no temp file left


def test_write_obj_float64_coordinates_and_arbitrary_colours(tmp_path):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)) * 1e3
    c = rng.random((50, 3))
    f = rng.integers(0, 50, (30, 3))
    p = tmp_path / "r.obj"
    write_obj(p, v, f, c)
    v2, f2, c2 = read_obj(p)
    assert np.array_equal(v2, v) and np.array_equal(f2, f)
    assert np.array_equal(c2, c.astype(np.float32))


def test_write_obj_is_atomic(room, tmp_path, monkeypatch):
    p = tmp_path / "scene.obj"
    p.write_text("old content\n")
    real_replace = os.replace

    def boom(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_obj(p, room.vertices, room.faces, room.colors)
    monkeypatch.setattr(os, "replace", real_replace)
    assert p.read_text() == "old content\n"
    assert sorted(os.listdir(tmp_path)) == ["scene.obj"]


@pytest.mark.parametrize(
    "args",
    [
        (np.zeros((3, 2)), np.zeros((1, 3), int), np.zeros((3, 3))),
        (np.zeros((3, 3)), np.zeros((1, 3), int), np.zeros((2, 3))),
        (np.zeros((3, 3)), np.array([[0, 1, 3]]), np.zeros((3, 3))),
        (np.full((3, 3), np.nan), np.array([[0, 1, 2]]), np.zeros((3, 3))),
    ],
)
def test_write_obj_rejects_bad_arrays(tmp_path, args):
    with pytest.raises(ValueError):
        write_obj(tmp_path / "x.obj", *args)
    assert os.listdir(tmp_path) == []


def test_obj_is_loadable_as_scene(room, tmp_path):
    p = tmp_path / "scene.obj"
    write_obj(p, room.vertices, room.faces, room.colors)
    np.save(tmp_path / "scene.labels.npy", room.labels)
    assert_same(load_scene(p), room)


def test_read_obj_colors_requires_colours(tmp_path):
    p = tmp_path / "plain.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert read_obj(p)[2] is None
    with pytest.raises(SceneError, match="no vertex colours"):
        read_obj_colors(p)


def test_scannet_sized_io_is_fast(tmp_path):
    big = make_room(seed=1, target_vertices=90000)
    mesh, _ = write_scannet_pair(big, tmp_path)
    t0 = time.perf_counter()
    scene = load_scene(mesh)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    write_obj(tmp_path / "big.obj", scene.vertices, scene.faces, scene.colors)
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    v, f, c = read_obj(tmp_path / "big.obj")
    t_read = time.perf_counter() - t0
    assert np.array_equal(v, big.vertices) and np.array_equal(f, big.faces)
    assert t_load < 2.0 and t_write < 2.0 and t_read < 3.0, (t_load, t_write, t_read)
