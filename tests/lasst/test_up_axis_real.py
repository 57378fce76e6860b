"""The up axis from geometry alone on every real scan in ../shared/scans: each written as a plain
``x y z rgb`` PLY under a name that says nothing (no dataset layout, no app's header), as it is
and turned so that up lies along another axis."""

from pathlib import Path

import numpy as np
import pytest
import trimesh
from plyfile import PlyData, PlyElement

from lasst.gravity import convention_up, detect_up_axis
from lasst.labeling.structure import label_structure
from lasst.scene import load_scene

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"
#: scan file -> its up axis, as its release says.
REAL = {
    "scene0470_00/scene0470_00_vh_clean_2.ply": "+z",
    "scene0000_00/scene0000_00_vh_clean_2.ply": "+z",
    "3rscan_0ad2d3a1/labels.instances.annotated.v2.ply": "+z",
    "3rscan_0ad2d3a3/labels.instances.annotated.v2.ply": "+z",
    "3rscan_0ad2d3a7/labels.instances.annotated.v2.ply": "+z",
    "phonescan_washroom/textured_output.obj": "+y",
}
#: proper rotations (rows: where x, y, z go) and what each does to an axis.
TURNS = {
    "as it is": np.eye(3),
    "x->y->z->x": np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]),
    "z->-x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),
}
_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
         "+z": (0, 0, 1), "-z": (0, 0, -1)}


def _turned(axis: str, rotation: np.ndarray) -> str:
    vec = rotation @ np.asarray(_AXES[axis], dtype=float)
    return next(name for name, a in _AXES.items() if np.allclose(a, vec))


def _neutral_ply(src: Path, dest: Path, rotation: np.ndarray) -> Path:
    mesh = trimesh.load(src, force="mesh", process=False)
    v = np.asarray(mesh.vertices) @ rotation.T
    vertex = np.zeros(len(v), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"),
                                      ("green", "u1"), ("blue", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = v.T
    vertex["red"] = vertex["green"] = vertex["blue"] = 128
    face = np.zeros(len(mesh.faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = np.asarray(mesh.faces)
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")]).write(
        str(dest))
    return dest


@pytest.mark.parametrize("turn", list(TURNS))
@pytest.mark.parametrize("scan", list(REAL))
def test_up_axis_from_geometry_on_real_scans(tmp_path, scan, turn):
    src = SCANS / scan
    if not src.is_file():
        pytest.skip(f"the real scan {src} is not there (../shared/scans beside the repository)")
    path = _neutral_ply(src, tmp_path / "room.ply", TURNS[turn])
    assert convention_up(path) is None          # nothing in the file says which way is up
    want = _turned(REAL[scan], TURNS[turn])
    scene = load_scene(path)
    found = detect_up_axis(scene.vertices, scene.faces)
    assert found.axis == want, (found.axis, found.scores)
    if turn == "as it is":
        result = label_structure(scene)
        assert result.up_axis == want and result.up_how.startswith("geometry")
