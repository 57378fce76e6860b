"""Which way is up in a room mesh, from its geometry alone.

Scanner apps write rooms gravity-aligned along one coordinate axis, but not always the same one
(glTF and most phone exports are y-up, ScanNet and SceneNN z-up). The six signed axes are the
candidates; each is scored by two effects of gravity on what stands inside a room, measured on the
faces that are not part of the room's six bounding planes (floor, ceiling, walls):

- *facing*: furniture shows its tops and hides its undersides (a scan never sees them; an
  open-bottom box stands on the floor), so more interior area faces up than down; along a
  horizontal axis the two sides of a piece of furniture cancel;
- *lowness*: furniture stands on the floor, so interior area sits in the lower part of the
  floor-to-ceiling span.

The score of an axis is facing + (0.5 - mean relative height); the axis with the largest
magnitude wins and its sign says which end is the floor. An empty room has no interior faces:
then the shortest extent is taken as the vertical (rooms are wider than they are tall), +.

Geometry is the last resort: :func:`convention_up` first reads what the file says of itself
(its format, the app that wrote it, the dataset layout it belongs to).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AXIS_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")
AXIS_VECTORS = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}
# A face counts as facing along an axis above this |cosine| (about 25 degrees).
_ALIGNED = 0.9
# Faces this close to an end of the bounding box (fraction of its extent) are bounding planes.
_END_BAND = 0.03


@dataclass(frozen=True)
class UpAxis:
    """The detected up axis: ``axis`` one of :data:`AXIS_NAMES`; ``scores`` per unsigned axis
    (x, y, z; the sign of a score is the sign of its up end); ``how`` how it was decided."""

    axis: str
    scores: tuple[float, float, float]
    how: str

    @property
    def vector(self) -> np.ndarray:
        return np.asarray(AXIS_VECTORS[self.axis])


def parse_axis(text: str) -> str:
    """``"y"``/``"+Y"``/``"-z"`` -> a name of :data:`AXIS_NAMES`; ``ValueError`` otherwise."""
    t = str(text).strip().lower()
    if t in ("x", "y", "z"):
        t = "+" + t
    if t not in AXIS_NAMES:
        raise ValueError(f"an up axis must be one of x, y, z, +x, -x, +y, -y, +z, -z, got {text!r}")
    return t


#: Phone-scan apps and what marks their exports: ARKit's world frame is y up, and so is every
#: export of the apps built on it (a marker is matched in the file's first lines, lower case).
_Y_UP_APPS = (
    ("3D Scanner App", ("3d scanner app", "3dscannerapp")),
    ("Polycam", ("polycam",)),
    ("Scaniverse", ("scaniverse",)),
    ("ARKit (Model I/O)", ("modeli/o", "model i/o", "arkit")),
)
#: File names the apps give their exports.
_Y_UP_NAMES = {"textured_output.obj": "3D Scanner App"}
#: Dataset layouts, z up as their releases describe them.
_Z_UP_LAYOUTS = (("_vh_clean_2.ply", "ScanNet"), ("_vh_clean.ply", "ScanNet"),
                 ("labels.instances.annotated.v2.ply", "3RScan"),
                 ("labels.instances.annotated.ply", "3RScan"), ("mesh.refined.v2.obj", "3RScan"),
                 ("mesh.refined.obj", "3RScan"))


def convention_up(path, head: bytes | None = None) -> tuple[str, str] | None:
    """``(axis, evidence)`` when the file's format, the app that wrote it or its dataset layout
    fixes its up axis; None when the file says nothing (then geometry decides).

    glTF fixes y up; 3D Scanner App, Polycam, Scaniverse and ARKit exports are y up (ARKit's
    frame), known by a marker in the file's first 4 KiB (its header comment, a glTF generator,
    an MTL name) or by the name the app gives its file; ScanNet and 3RScan meshes are z up.
    """
    from pathlib import Path

    p = Path(path)
    name = p.name.lower()
    if head is None:
        try:
            with open(p, "rb") as fh:
                head = fh.read(4096)
        except OSError:
            head = b""
    text = head[:4096].decode("latin-1").lower()
    if p.suffix.lower() in (".glb", ".gltf") or head[:4] == b"glTF":
        return "+y", "glTF convention"
    for app, markers in _Y_UP_APPS:
        hit = next((mk for mk in markers if mk in text), None)
        if hit is not None:
            return "+y", f"{app} export ('{hit}' in the file's header): y up"
    if name in _Y_UP_NAMES:
        return "+y", f"{_Y_UP_NAMES[name]} export (its file name {p.name}): y up"
    for suffix, dataset in _Z_UP_LAYOUTS:
        if name.endswith(suffix):
            return "+z", f"{dataset} layout (*{suffix}): z up"
    return None


def face_geometry(vertices: np.ndarray, faces: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(unit normals (m,3), areas (m,), centroids (m,3))``; degenerate faces get normal 0."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return normals, norm / 2.0, tri.mean(axis=1)


def detect_up_axis(vertices: np.ndarray, faces: np.ndarray) -> UpAxis:
    """The signed coordinate axis that points up in this room mesh (see the module docstring)."""
    v = np.asarray(vertices, dtype=np.float64)
    normals, areas, centroids = face_geometry(v, np.asarray(faces))
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = np.maximum(hi - lo, 1e-12)
    rel = (centroids - lo) / extent
    bounding = np.zeros(len(areas), dtype=bool)
    for k in range(3):
        aligned = np.abs(normals[:, k]) > _ALIGNED
        bounding |= aligned & ((rel[:, k] < _END_BAND) | (rel[:, k] > 1 - _END_BAND))
    interior = ~bounding & (areas > 0)
    a = areas[interior]
    total = float(a.sum())
    if total <= 1e-9 * float(areas.sum()):
        k = int(np.argmin(extent))
        return UpAxis(AXIS_NAMES[2 * k], (0.0, 0.0, 0.0), "shortest extent (no furniture)")
    scores = []
    for k in range(3):
        n = normals[interior, k]
        facing = float((a * np.sign(n) * (np.abs(n) > _ALIGNED)).sum()) / total
        lowness = 0.5 - float((a * rel[interior, k]).sum()) / total
        scores.append(facing + lowness)
    k = int(np.argmax(np.abs(scores)))
    name = AXIS_NAMES[2 * k + (0 if scores[k] >= 0 else 1)]
    return UpAxis(name, tuple(float(s) for s in scores), "geometry")


def rotation_to_z_up(axis: str) -> np.ndarray:
    """``(3, 3)`` proper rotation ``M`` with ``M @ up = +z`` (scene = input @ M.T).

    For ``+y`` this is the usual y-up to z-up turn (x stays, y becomes -z, z becomes y), the one
    Blender applies to glTF files.
    """
    up = np.asarray(AXIS_VECTORS[parse_axis(axis)])
    x_axis = np.array([0.0, 1.0, 0.0]) if abs(up[0]) > 0.5 else np.array([1.0, 0.0, 0.0])
    y_axis = np.cross(up, x_axis)
    return np.stack([x_axis, y_axis, up])
