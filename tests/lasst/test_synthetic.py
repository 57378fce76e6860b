import numpy as np
import pytest
from plyfile import PlyData

from lasst.scene import Scene, load_scene
from lasst.testing.synthetic import (
    connected_components,
    label_palette,
    make_room,
    write_scannet_pair,
)


@pytest.fixture(scope="module")
def room():
    return make_room(seed=0)


def test_default_room_is_small_and_labelled(room):
    assert isinstance(room, Scene)
    assert 5000 <= room.n_vertices <= 10000
    assert room.vertices.dtype == np.float64 and room.vertices.shape == (room.n_vertices, 3)
    assert room.faces.dtype == np.int64 and room.faces.shape[1] == 3
    assert room.colors.dtype == np.float32 and room.colors.shape == (room.n_vertices, 3)
    assert room.labels.dtype == np.int64 and room.labels.shape == (room.n_vertices,)
    cats = room.categories()
    for required in (1, 2, 5, 6, 7, 24):
        assert cats.get(required, 0) > 0, required
    assert (3 in cats) or (4 in cats)
    assert 0 not in cats
    assert room.has_colors and room.warnings == ()


def test_deterministic_and_seed_dependent(room):
    again = make_room(seed=0)
    assert np.array_equal(again.vertices, room.vertices)
    assert np.array_equal(again.colors, room.colors)
    other = make_room(seed=1)
    assert not (
        other.n_vertices == room.n_vertices and np.array_equal(other.vertices, room.vertices)
    )


def test_z_up_open_top_metres(room):
    lo, hi = room.vertices.min(0), room.vertices.max(0)
    assert 3.0 < hi[0] - lo[0] < 7.0 and 3.0 < hi[1] - lo[1] < 6.0
    assert 2.0 < hi[2] - lo[2] < 3.5
    # open top: nothing spans the room at ceiling height (only the walls' top edges reach it)
    top = room.vertices[:, 2] > hi[2] - 1e-6
    assert set(np.unique(room.labels[top])) == {1}


def test_colours_are_distinct_per_category_and_8bit_exact(room):
    assert np.array_equal(np.round(room.colors * 255) / 255, room.colors.astype(np.float64).astype(np.float32))
    means = {k: room.colors[room.labels == k].mean(0) for k in room.categories()}
    keys = list(means)
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            # the walls and the fridge are both whitish; everything else differs clearly
            if {keys[i], keys[j]} <= {1, 24, 4}:
                continue
            assert np.abs(means[keys[i]] - means[keys[j]]).max() > 0.05, (keys[i], keys[j])
    assert room.colors.std(0).min() > 0  # per-vertex noise


def test_every_object_is_closed_with_its_own_vertices(room):
    import trimesh

    comp = connected_components(room.n_vertices, room.faces)
    for c in range(int(comp.max()) + 1):
        labels = np.unique(room.labels[comp == c])
        assert labels.size == 1  # a box never shares vertices with another category
    mesh = trimesh.Trimesh(room.vertices, room.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals


def test_scannet_sized_room():
    big = make_room(seed=3, target_vertices=90000)
    assert 85000 <= big.n_vertices <= 95000
    assert 160000 <= big.n_faces <= 190000


def test_resolution_overrides_target():
    coarse = make_room(seed=0, resolution=0.5)
    fine = make_room(seed=0, resolution=0.1)
    assert coarse.n_vertices < fine.n_vertices


@pytest.mark.parametrize("second, label", [("bed", 4), ("cabinet", 3)])
def test_second_object(second, label):
    scene = make_room(seed=0, second=second, with_picture=False)
    assert label in scene.categories() and 11 not in scene.categories()


@pytest.mark.parametrize(
    "kwargs", [{"target_vertices": 10}, {"resolution": 0}, {"second": "piano"}, {"size": (0.5, 4, 2)}]
)
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        make_room(**kwargs)


def test_scannet_pair_is_exactly_the_v2_binary_layout(room, tmp_path):
    mesh_path, labels_path = write_scannet_pair(room, tmp_path, name="scene0042_00")
    assert mesh_path.name == "scene0042_00_vh_clean_2.ply"
    assert labels_path.name == "scene0042_00_vh_clean_2.labels.ply"

    header = mesh_path.read_bytes().split(b"end_header\n")[0].decode()
    lines = [ln for ln in header.splitlines() if not ln.startswith("comment")]
    assert lines == [
        "ply",
        "format binary_little_endian 1.0",
        f"element vertex {room.n_vertices}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "property uchar alpha",
        f"element face {room.n_faces}",
        "property list uchar int vertex_indices",
    ]
    lheader = labels_path.read_bytes().split(b"end_header\n")[0].decode()
    llines = [ln for ln in lheader.splitlines() if not ln.startswith("comment")]
    assert llines == lines[:10] + ["property ushort label"] + lines[10:]

    ply = PlyData.read(str(mesh_path))
    assert ply.byte_order == "<" and not ply.text
    v = ply["vertex"].data
    assert v.dtype.descr == [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "|u1"),
                             ("green", "|u1"), ("blue", "|u1"), ("alpha", "|u1")]
    assert np.array_equal(np.stack([v["x"], v["y"], v["z"]], 1), room.vertices.astype(np.float32))
    assert np.array_equal(np.stack([v["red"], v["green"], v["blue"]], 1),
                          np.round(room.colors * 255).astype(np.uint8))
    faces = np.stack(ply["face"].data["vertex_indices"])
    assert np.array_equal(faces, room.faces)

    lab = PlyData.read(str(labels_path))
    lv = lab["vertex"].data
    assert lv["label"].dtype == np.uint16
    assert np.array_equal(lv["label"], room.labels)
    assert np.array_equal(np.stack([lv["red"], lv["green"], lv["blue"]], 1), label_palette(room.labels))
    assert np.array_equal(np.stack(lab["face"].data["vertex_indices"]), room.faces)

    # file size is exactly header + 16 bytes per vertex + 13 bytes per face
    body = len(mesh_path.read_bytes()) - len(header) - len("end_header\n")
    assert body == 16 * room.n_vertices + 13 * room.n_faces


def test_scannet_pair_round_trips_through_load_scene(room, tmp_path):
    mesh_path, _ = write_scannet_pair(room, tmp_path)
    scene = load_scene(mesh_path)
    assert np.array_equal(scene.vertices, room.vertices)
    assert np.array_equal(scene.faces, room.faces)
    assert np.array_equal(scene.colors, room.colors)
    assert np.array_equal(scene.labels, room.labels)
    assert scene.categories() == room.categories()


def test_label_palette():
    pal = label_palette(np.arange(41))
    assert pal.shape == (41, 3) and pal.dtype == np.uint8
    assert np.array_equal(pal[0], [0, 0, 0])
    assert len({tuple(c) for c in pal.tolist()}) == 41


def test_every_name_lasst_synthetic_exported_before_the_split_is_still_there():
    """The layout writers moved to lasst.testing.synthetic_layouts; lasst.testing.synthetic re-exports them, so
    ``from lasst.testing.synthetic import make_room, write_scannet_pair`` and the rest keep working."""
    import lasst.testing.synthetic as synthetic
    import lasst.testing.synthetic_layouts as layouts

    before = {"make_room", "make_open_room", "label_palette", "write_scannet_pair",
              "write_authors_layout", "write_single_ply", "write_obj_with_labels",
              "write_scenenn", "write_ply", "connected_components"}
    assert set(synthetic.__all__) == before
    for name in before:
        assert callable(getattr(synthetic, name)), name
    for name in layouts.__all__:
        assert getattr(synthetic, name) is getattr(layouts, name), name
