"""Which way is up in a room mesh, from its geometry alone.

Scanner apps write rooms gravity-aligned along one coordinate axis, but not always the same one
(glTF and most phone exports are y-up, ScanNet and SceneNN z-up). The six signed axes are the
candidates; each is scored by two effects of gravity on what stands inside a room, measured on
the faces that are not part of the room's large planes (floor, ceiling, walls):

- *support*: what stands in a room rests on its floor. The interior faces fall into connected
  pieces (a toilet, a cabinet, a chair); the share of their area in pieces that reach down to
  the lowest large plane facing up along an axis is high for the floor, lower for a wall (only
  what stands against that wall touches it, and a hanging sink touches no floor);
- *facing*: furniture shows its tops and hides its undersides (a scan never sees them), so more
  interior area faces up than down; along a horizontal axis the two sides cancel.

The score of a signed axis is support + facing; the largest wins. A large plane is a level, one
hundredth of the largest extent thick, holding at least :data:`_PLANE_SHARE` of the area of the
largest such level on any axis: measured on the scan, not a size. An empty room has no interior
faces: then the shortest extent is taken as the vertical (rooms are wider than they are tall), +.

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
# A level holding this share of the largest level's area is one of the room's large planes.
_PLANE_SHARE = 0.2
# An interior piece holding this share of the mesh's area is an object (not a crumb of noise).
_PIECE_SHARE = 0.002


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


def _large_planes(normals: np.ndarray, areas: np.ndarray, centroids: np.ndarray,
                  lo: np.ndarray, extent: np.ndarray, step: float):
    """Per face whether it lies in a large axis-aligned plane, and per signed end the position of
    the outermost large plane facing inwards there (None where there is none)."""
    levels = []
    for k in range(3):
        aligned = np.abs(normals[:, k]) > _ALIGNED
        count = int(extent[k] / step) + 1
        index = np.clip(np.floor((centroids[:, k] - lo[k]) / step).astype(np.int64), 0, count - 1)
        per_sign = []
        for sign in (1, -1):
            mine = aligned & (np.sign(normals[:, k]) == sign)
            hist = np.bincount(index[mine], weights=areas[mine], minlength=count)
            per_sign.append((mine, np.convolve(hist, np.ones(3), mode="same")))
        levels.append((index, per_sign))
    largest = max(float(h.max()) for _, per_sign in levels for _, h in per_sign)
    planar = np.zeros(len(areas), dtype=bool)
    ends = {}
    for k, (index, per_sign) in enumerate(levels):
        for (mine, hist), sign, end in zip(per_sign, (1, -1), ("low", "high")):
            big = hist >= _PLANE_SHARE * largest
            planar |= mine & big[index]
            where = np.flatnonzero(big)
            # the floor faces up at the low end; a plane at the high end facing down is a ceiling
            ends[(k, end)] = None if not len(where) else \
                lo[k] + (where[0] if sign > 0 else where[-1]) * step + 0.5 * step
    return planar, ends


def detect_up_axis(vertices: np.ndarray, faces: np.ndarray) -> UpAxis:
    """The signed coordinate axis that points up in this room mesh (see the module docstring)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from lasst.labeling.surfaces import face_pairs

    v, weld = np.unique(np.asarray(vertices, dtype=np.float64), axis=0, return_inverse=True)
    f = weld.reshape(-1)[np.asarray(faces)]
    normals, areas, centroids = face_geometry(v, f)
    lo, hi = v.min(axis=0), v.max(axis=0)
    extent = np.maximum(hi - lo, 1e-12)
    step = 0.01 * float(extent.max())
    planar, ends = _large_planes(normals, areas, centroids, lo, extent, step)
    interior = ~planar & (areas > 0)
    total = float(areas[interior].sum())
    if total <= 1e-9 * float(areas.sum()):
        k = int(np.argmin(extent))
        return UpAxis(AXIS_NAMES[2 * k], (0.0, 0.0, 0.0), "shortest extent (no furniture)")
    inner = f[interior]
    # pieces join across shared edges: a vertex shared by two objects does not join them
    pairs = face_pairs(inner)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(inner),) * 2)
    _, piece = connected_components(graph, directed=False)
    ids, which = np.unique(piece, return_inverse=True)
    area = np.bincount(which, weights=areas[interior])
    # pieces holding a little of the interior are objects; crumbs of noise are not
    objects = area >= _PIECE_SHARE * float(areas.sum())
    if not objects.any():
        objects[:] = True
    corners = v[inner]
    scores = []
    for k in range(3):
        n = normals[interior, k]
        facing = float((areas[interior] * np.sign(n) * (np.abs(n) > _ALIGNED)).sum()) / total
        low = np.full(len(ids), np.inf)
        high = np.full(len(ids), -np.inf)
        np.minimum.at(low, which, corners[:, :, k].min(axis=1))
        np.maximum.at(high, which, corners[:, :, k].max(axis=1))
        pair = []
        for end, sign in (("low", 1.0), ("high", -1.0)):
            at = ends[(k, end)]
            if at is None:
                support = 0.0
            else:
                reach = low <= at + 2 * step if end == "low" else high >= at - 2 * step
                support = float(area[objects & reach].sum() / area[objects].sum())
            pair.append(support + sign * facing)
        scores.append(pair[0] if pair[0] >= pair[1] else -pair[1])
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
