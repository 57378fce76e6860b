"""Floor, ceiling and walls from geometry alone: the room's large bounding planes.

1. Up: :func:`lasst.gravity.detect_up_axis` (or a given axis). Heights are measured along it.
2. Floor: Open3D's RANSAC plane fit (``segment_plane``) on points spread evenly over the area of
   the near-horizontal faces in the lowest 15 % of the room's height; every face lying in that plane (all three
   corners within the tolerance, normal within 25 degrees of it) is floor.
3. Ceiling: the same in the highest 15 %, kept only when it covers at least 30 % of the floor's
   area (phone scans often have no ceiling, and a high shelf is not one).
4. Walls: RANSAC planes fitted one after another on the near-vertical faces (each fit removes its
   inliers); a plane is a wall when it is vertical, spans at least half the floor-to-top height
   and a quarter of it in width, and bounds the room: at most 3 % of the room's vertices lie
   beyond it (by more than the tolerance). That last test is what separates a wall from the
   front of a wardrobe, with the room on both sides of it.
5. Everything else stays unlabelled (0). A vertex takes the class holding most of the area of its
   faces.

The tolerance is 1 % of the floor-to-top height (2.6 cm in a 2.6 m room): it takes in scanner
noise and keeps a picture a few centimetres in front of its wall off the wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lasst.gravity import AXIS_NAMES, AXIS_VECTORS, UpAxis, detect_up_axis, face_geometry, \
    parse_axis

WALL, FLOOR, CEILING = 1, 2, 22
_HORIZONTAL = 0.9    # |cos| between a face normal and up for a floor or ceiling face
_VERTICAL = 0.25     # |cos| below which a face is part of a wall candidate
_BAND = 0.15         # floor / ceiling candidates: lowest / highest fraction of the height
_BEYOND = 0.03       # a wall has at most this fraction of the room's vertices behind it
_MAX_PLANES = 40
_SAMPLES = 4000      # area samples each RANSAC fit runs on


@dataclass(frozen=True)
class StructureResult:
    """What :func:`label_structure` found.

    Attributes:
        labels: ``(n,) int64``: 1 wall, 2 floor, 22 ceiling, 0 everything else.
        up: ``(3,)`` the up direction in the scene's frame.
        up_axis: the up axis in the file's own frame (``"+y"`` for a y-up GLB).
        up_how: how the up axis was decided.
        floor_height: the floor's height along ``up_axis``, in the file's frame and units.
        ceiling_height: the ceiling's, or None when the room has none.
        walls: how many wall planes were found.
    """

    labels: np.ndarray
    up: np.ndarray
    up_axis: str
    up_how: str
    floor_height: float
    ceiling_height: float | None
    walls: int

    def summary(self) -> dict:
        """The JSON-ready description recorded in a label file's sidecar."""
        ids, counts = np.unique(self.labels, return_counts=True)
        return {"up_axis": self.up_axis, "up_how": self.up_how,
                "floor_height": round(self.floor_height, 6),
                "ceiling_height": None if self.ceiling_height is None
                else round(self.ceiling_height, 6),
                "walls": self.walls,
                "vertices": {str(int(i)): int(c) for i, c in zip(ids, counts)}}


def _surface_samples(vertices: np.ndarray, faces: np.ndarray, areas: np.ndarray,
                     count: int, seed: int) -> np.ndarray:
    """``count`` points spread uniformly over the given faces' area.

    RANSAC counts points, so it would favour finely tessellated furniture over a coarse wall if
    it were run on vertices or face centroids; on area samples it favours the largest surface.
    """
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(faces), size=count, p=areas / areas.sum())
    r1, r2 = rng.random(count), rng.random(count)
    flip = r1 + r2 > 1
    r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
    tri = vertices[faces[pick]]
    return tri[:, 0] + r1[:, None] * (tri[:, 1] - tri[:, 0]) + r2[:, None] * (tri[:, 2] - tri[:, 0])


_RANSAC_HYPOTHESES = 500   # planes tried, in batches
_RANSAC_BATCH = 50


def _ransac_hypotheses(points: np.ndarray, band: float,
                       rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """``(unit normal, offset)`` of the plane through 3 sampled points that has the most points
    within ``band``; the hypotheses are scored a batch at a time as one matrix product."""
    best_count, best = -1, (np.array([0.0, 0.0, 1.0]), 0.0)
    for _ in range(_RANSAC_HYPOTHESES // _RANSAC_BATCH):
        tri = points[rng.integers(0, len(points), size=(_RANSAC_BATCH, 3))]   # (k, 3, 3)
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(normals, axis=1)
        ok = length > 1e-12                     # three distinct, non-collinear points
        if not ok.any():
            continue
        normals = normals[ok] / length[ok, None]
        offsets = -np.einsum("ij,ij->i", normals, tri[ok, 0])
        counts = (np.abs(points @ normals.T + offsets) < band).sum(axis=0)
        k = int(counts.argmax())
        if counts[k] > best_count:
            best_count, best = int(counts[k]), (normals[k], float(offsets[k]))
    return best


def _ransac_plane(points: np.ndarray, tol: float, seed: int) -> tuple[np.ndarray, float]:
    """``(unit normal, offset)`` of the plane ``n . x + d = 0`` holding the most points.

    RANSAC runs at half the tolerance, then the plane is refitted by least squares to its
    inliers twice: a loose RANSAC band prefers a slightly tilted plane through a wall and the
    backs of the furniture standing a few centimetres in front of it.
    """
    n, d = _ransac_hypotheses(points, tol / 2, np.random.default_rng(seed))
    for _ in range(2):
        near = points[np.abs(points @ n + d) < tol / 2]
        if len(near) < 3:
            break
        centre = near.mean(axis=0)
        refit = np.linalg.svd(near - centre, full_matrices=False)[2][-1]
        n = refit if refit @ n >= 0 else -refit
        d = -float(n @ centre)
    return n, d


def _in_plane(vertices, faces, normals, candidates, n, d, tol) -> np.ndarray:
    """Candidate faces whose corners lie within ``tol`` of the plane and that face along it."""
    dist = np.abs(vertices @ n + d)
    corners = dist[faces].max(axis=1) < tol
    return candidates & corners & (np.abs(normals @ n) > _HORIZONTAL)


def _vertex_vote(n_vertices: int, faces: np.ndarray, areas: np.ndarray,
                 face_class: np.ndarray, classes: tuple[int, ...]) -> np.ndarray:
    """Per vertex, the class (of ``classes``) holding the most area among its faces."""
    votes = np.zeros((n_vertices, len(classes)))
    for k, c in enumerate(classes):
        w = np.where(face_class == c, areas, 0.0) + (1e-12 if c == 0 else 0.0)
        for j in range(3):
            np.add.at(votes[:, k], faces[:, j], w)
    return np.asarray(classes, dtype=np.int64)[votes.argmax(axis=1)]


def _axis_name(vector: np.ndarray) -> str:
    best = max(AXIS_NAMES, key=lambda a: float(np.dot(AXIS_VECTORS[a], vector)))
    return best


def label_structure(scene, up: str | None = None, seed: int = 0) -> StructureResult:
    """Label floor, ceiling and walls of ``scene`` (a :class:`lasst.scene.Scene`).

    Args:
        scene: the room; its ``frame`` (if any) says how heights map back to the file.
        up: the up axis in the scene's frame (``"+z"``...); None detects it.
        seed: seed of the RANSAC fits (the result is reproducible).

    Raises:
        ValueError: when no floor plane can be found (the mesh is not a room).
    """
    v = scene.vertices
    f = scene.faces
    normals, areas, centroids = face_geometry(v, f)
    if up is None:
        found: UpAxis = detect_up_axis(v, f)
        axis, how = found.axis, found.how
    else:
        axis, how = parse_axis(up), "given"
    if scene.frame is not None and scene.frame.how == "given" and up is None:
        axis, how = "+z", "given"
    u = np.asarray(AXIS_VECTORS[axis])
    height = v @ u
    h0, h1 = float(height.min()), float(height.max())
    span = h1 - h0
    if span <= 0:
        raise ValueError(f"{scene.source}: the mesh is flat along its up axis {axis}; it is not a room")
    tol = 0.01 * span
    face_h = centroids @ u
    up_cos = normals @ u
    face_class = np.zeros(len(f), dtype=np.int64)

    horizontal = np.abs(up_cos) > _HORIZONTAL
    low = horizontal & (face_h < h0 + _BAND * span)
    if np.count_nonzero(low) < 3:
        raise ValueError(f"{scene.source}: no floor found: no horizontal faces at the bottom of "
                         f"the mesh along its up axis {axis}")
    n, d = _ransac_plane(_surface_samples(v, f[low], areas[low], _SAMPLES, seed), tol, seed)
    if abs(float(n @ u)) < _HORIZONTAL:
        n, d = u, -float(np.median(face_h[low]))
    if n @ u < 0:
        n, d = -n, -d
    floor = _in_plane(v, f, normals, horizontal, n, d, tol)
    face_class[floor] = FLOOR
    floor_point = -d * n
    floor_area = float(areas[floor].sum())

    ceiling_point = None
    high = horizontal & (face_h > h1 - _BAND * span) & ~floor
    if np.count_nonzero(high) >= 3 and areas[high].sum() >= 0.3 * floor_area:
        cn, cd = _ransac_plane(_surface_samples(v, f[high], areas[high], _SAMPLES, seed + 1),
                               tol, seed + 1)
        if abs(float(cn @ u)) >= _HORIZONTAL:
            ceiling = _in_plane(v, f, normals, high, cn, cd, tol)
            if areas[ceiling].sum() >= 0.3 * floor_area:
                face_class[ceiling] = CEILING
                ceiling_point = -cd * cn
    top = h1 if ceiling_point is None else float(ceiling_point @ u)
    floor_h = float(floor_point @ u)

    pool = (np.abs(up_cos) < _VERTICAL) & (face_class == 0)
    walls = 0
    vertical_area = float(areas[pool].sum())
    for i in range(_MAX_PLANES):
        # what is left is furniture sides and clutter once most of the vertical area is gone
        if np.count_nonzero(pool) < 10 or areas[pool].sum() <= 0.05 * vertical_area:
            break
        wn, wd = _ransac_plane(_surface_samples(v, f[pool], areas[pool], _SAMPLES, seed + 2 + i),
                               tol, seed + 2 + i)
        near = pool & (np.abs(centroids @ wn + wd) < tol)
        inliers = _in_plane(v, f, normals, near, wn, wd, tol)
        if np.count_nonzero(inliers) == 0:
            pool &= ~near
            continue
        pool &= ~(near | inliers)
        if abs(float(wn @ u)) > _VERTICAL:
            continue
        corner_h = height[f[inliers]]
        if corner_h.max() - corner_h.min() < 0.5 * (top - floor_h):
            continue
        along = np.cross(u, wn)
        width = v[f[inliers]].reshape(-1, 3) @ along
        if width.max() - width.min() < 0.25 * (top - floor_h):
            continue
        side = v @ wn + wd
        beyond = min(np.mean(side > tol), np.mean(side < -tol))
        if beyond > _BEYOND:
            continue
        face_class[inliers] = WALL
        walls += 1
    labels = _vertex_vote(len(v), f, areas, face_class, (0, WALL, FLOOR, CEILING))

    rotation = np.eye(3) if scene.frame is None else scene.frame.rotation
    up_in = rotation @ u
    input_axis = _axis_name(up_in)
    up_vec = np.asarray(AXIS_VECTORS[input_axis])
    floor_in = float((rotation @ floor_point) @ up_vec)
    ceiling_in = None if ceiling_point is None else float((rotation @ ceiling_point) @ up_vec)
    return StructureResult(labels=labels, up=u, up_axis=input_axis, up_how=how,
                           floor_height=floor_in, ceiling_height=ceiling_in, walls=walls)
