"""Floor, ceiling and walls from geometry alone, made to hold on real scans.

Real scans are not the six planes of a box: floors warp by several centimetres, scanner noise
tilts many small triangles far from their surface, walls bend, are broken by doors, windows and
furniture, and have geometry scanned beyond them; a scan may stop below the ceiling. So planes
only seed each surface, which then grows over the smooth connected surface they touch, within
bands measured on the scan itself.

1. Up: a given axis, else what the file says (:func:`lasst.gravity.convention_up`: glTF and
   phone-scan exports y up, ScanNet and 3RScan z up), else
   :func:`lasst.gravity.detect_up_axis`. Heights are measured along it. A mesh cut into one
   piece per annotated object (3RScan) is welded first.
   The tolerance ``tol`` is 1 % of the floor-to-top height.
2. Floor: the plane through the densest level of the near-horizontal faces in the lowest 15 %
   of the height (the height holding the most area, then a trimmed least-squares fit: no random
   sampling, which tilts the plane of a warped floor from seed to seed); faces within 2 tol of
   it seed the floor. The floor's band is six robust standard deviations of those faces'
   heights about the plane (between 2 and 8 tol: the warp of a real floor). The floor is every
   smooth connected region of faces leaning less than 60 degrees within that band that the
   seeds hold a fifth of; a region at another level than the largest counts only when it holds
   half its area (:func:`_main_pieces`).
3. Ceiling: the same on the faces looking down in the top third of the floor-to-top height (a
   ceiling lowered in part, under a slanted or raised part, is no longer at the scan's top),
   kept only when it covers at least a tenth of the floor's area (phone scans often have no
   ceiling; undersides above head height are seen only when the ceiling is scanned).
4. Walls: RANSAC planes fitted one after another on the near-vertical faces (each fit removes
   its inliers); a plane is a wall when it is vertical, spans half the floor-to-top height and
   a quarter of it in width, bounds the floor's footprint (at most 15 % of the floor's area
   beyond it, the floor coming near it: what is scanned beyond a door or window does not count),
   and has no parallel wall standing just behind it on a surface of its own (furniture lined
   up in front of a wall); it reaches within a tenth of the floor-to-top height of the top of
   what is scanned above it and up to 0.3 of that height behind it (a cabinet, a refrigerator
   or a door standing open stops below the wall behind it), and is flat: the normals of its
   faces turn from it by at most 2.25 times the mean angle by which the floor's turn from up
   (this scan's noise on a flat surface; a curtain's folds turn them several times further):
   :mod:`lasst.labeling.walls`. The walls then take the smooth connected regions of faces steeper
   than 41 degrees near their planes (within a band measured on their inliers) that their
   inliers touch; a picture hung in front of a wall is its own surface and stays off it, and so
   is a face whose neighbourhood folds more than 5 times the floor's noise (a curtain).
   What the floor grows into but stands on it comes off again (:func:`_trays_and_boxes`),
   measured against the floor's local level (the median height of its faces within 10-15
   tol, :class:`_Level`) in its roughness (the robust spread of its faces about that level):
   a shower tray, a piece at the floor's level reached from the rest only over a rim more than
   2.5 roughnesses above the level along a quarter of its outline or more, and a box top or a
   mat, a piece that high with the floor below most of its outline; either covering 3 % to
   half of the main floor piece.
5. Per vertex: a vertex takes the class holding most of the area of its faces; then an
   unlabelled vertex at the floor's local level (:class:`_Level`), reached from the floor through such vertices, is floor (noisy
   triangles, the rounded seam between floor and wall): it may lie above that level by 2 of
   the floor's roughnesses (the robust spread of the floor's faces about their local level,
   measured on the scan), 3 within the seam along a wall. The bottom edges of boxes, mats and
   tray rims a few centimetres up stay off the floor. Everything else stays unlabelled (0).
   Where the mesh is cut into pieces (3RScan repeats the vertices along each object's
   outline), each copy of a vertex takes the vote of its own faces; the floor, grown over the
   welded mesh, reaches across a cut into the first rows of a toilet's or a bath's faces, so
   its faces on a piece it covers less than 0.3 of are that piece's
   (:func:`_pieces_of_others`).

How the multipliers were set: each is a ratio to something measured on the scan itself (its
height, its floor's noise, its floor's area); the ratios were chosen over the labelled scans
in ../shared/scans between the values that real walls and floors show and those of curtains,
doors, trays and shelves, with room either side (benchmarks/bench_labels.py shows the figures).

Each vertex also gets a confidence in [0, 1] (:func:`_vertex_vote`): how much of its faces'
area carries its label, weighted by how well each face fits (normal and distance to the band's
centre). Everything is deterministic for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lasst.gravity import AXIS_NAMES, AXIS_VECTORS, UpAxis, convention_up, detect_up_axis, \
    face_geometry, parse_axis
from lasst.labeling.surfaces import (face_pairs, regions_touching, robust_spread, smooth_regions,
                                     weighted_median)
from lasst.labeling.walls import WALL, find_walls

FLOOR, CEILING = 2, 22
_HORIZONTAL = 0.9    # |cos| between a face normal and up for a floor or ceiling seed face
_LEANING = 0.5       # |cos| above which a noisy face can still be part of a floor or ceiling
_BAND = 0.15         # floor / ceiling candidates: lowest / highest fraction of the height
_SEAM = 2            # tolerances: the width of the rounded floor-wall seam
_SEED_TOL = 2         # tolerances: plane inliers that seed the floor or ceiling
_FLOOR_K = 6          # robust deviations: the floor band, for the warp of a real floor
_SEED_SHARE = 0.2    # a smooth region joins a surface when this share of its area is seed
_FLOOR_TURN = 0.0    # cos of the sharpest turn a floor region crosses between faces
_CEILING_FROM = 2 / 3  # of the floor-to-top height: where a ceiling may begin
_CEILING_SHARE = 0.1   # of the floor's area: the least a ceiling covers (undersides above head
#                        height are seen only when the ceiling is scanned)
_OPEN_K = 2.0        # floor roughnesses: how far above its local level an open floor vertex lies
_SEAM_K = 3.0        # ... and one in the rounded seam along a wall
_RAISED_K = 2.5     # floor roughnesses: a face this far above the floor's local level is raised
_RIM_TOP = 4         # tolerances: the highest a tray's rim stands above the floor's level
_RIM_SHARE = 0.25    # of a tray's outline: how much of it is rim (a door sill: little of a room's)
_BASIN_SHARE = 0.03  # of the main floor piece's area: the least a tray or a box top covers
_RING_SHARE = 0.6    # of a raised piece's outline: how much of it the floor lies below
_LOCAL_R = 10        # tolerances: the radius over which the floor's local level is measured
_LEVEL_SHARE = 0.5   # a floor / ceiling level apart from the largest piece's holds this share of it
_PIECE_SHARE = 0.3   # a piece of a cut mesh is the floor's when the floor covers this share of it


@dataclass(frozen=True)
class StructureResult:
    """What :func:`label_structure` found.

    Attributes:
        labels: ``(n,) int64``: 1 wall, 2 floor, 22 ceiling, 0 everything else.
        confidence: ``(n,) float`` in [0, 1]: how sure each vertex's label is (see
            :func:`_vertex_vote`); 0.5 and above for a vertex all of whose faces are structure.
        up: ``(3,)`` the up direction in the scene's frame.
        up_axis: the up axis in the file's own frame (``"+y"`` for a y-up GLB).
        up_how: how the up axis was decided.
        floor_height: the floor's height along ``up_axis``, in the file's frame and units.
        ceiling_height: the ceiling's, or None when the room has none.
        walls: how many wall planes were found.
    """

    labels: np.ndarray
    confidence: np.ndarray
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


def _vertex_vote(n_vertices: int, faces: np.ndarray, areas: np.ndarray, face_class: np.ndarray,
                 face_conf: np.ndarray, classes: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex the class (of ``classes``, ``classes[0]`` = 0) holding the most area among
    its faces, and its confidence in [0, 1].

    A structure vertex's confidence is the confidence-weighted area of its faces of that class
    over the area of those faces and its unlabelled ones (a floor-wall corner is no less sure
    for touching a wall); an unlabelled vertex's is the unlabelled share of its faces' area.
    """
    votes = np.zeros((n_vertices, len(classes)))
    sure = np.zeros((n_vertices, len(classes)))
    for k, c in enumerate(classes):
        w = np.where(face_class == c, areas, 0.0) + (1e-12 if c == 0 else 0.0)
        for j in range(3):
            np.add.at(votes[:, k], faces[:, j], w)
            np.add.at(sure[:, k], faces[:, j], w * (face_conf if c else 1.0))
    best = votes.argmax(axis=1)
    rows = np.arange(n_vertices)
    total = votes.sum(axis=1)
    own = np.where(best == 0, total, votes[rows, best] + votes[:, 0])
    conf = np.clip(sure[rows, best] / np.maximum(own, 1e-30), 0.0, 1.0)
    return np.asarray(classes, dtype=np.int64)[best], conf


def _axis_name(vector: np.ndarray) -> str:
    best = max(AXIS_NAMES, key=lambda a: float(np.dot(AXIS_VECTORS[a], vector)))
    return best


@dataclass(frozen=True)
class _Mesh:
    """The room's arrays the steps share, heights along the up direction ``u``."""

    v: np.ndarray
    f: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    centroids: np.ndarray
    u: np.ndarray
    up_cos: np.ndarray
    face_h: np.ndarray
    pairs: np.ndarray


def _level_plane(m: _Mesh, band_faces: np.ndarray, tol: float) -> tuple[np.ndarray, float]:
    """``(unit normal along up, offset)`` of the plane through the densest level of the
    ``band_faces``: the height holding the most area (a histogram peak, tol/2 bins smoothed
    over three), then a plane fitted by area-weighted least squares to the faces near it,
    trimmed to three robust deviations, three times (a scan tilted a little stays fitted).

    No random sampling: on a warped floor, planes through three random points tilt one way or
    another from seed to seed, and the band around them with it.
    """
    h = m.face_h[band_faces]
    w = m.areas[band_faces]
    pts = m.centroids[band_faces]
    step = tol / 2
    index = np.floor((h - h.min()) / step).astype(np.int64)
    hist = np.bincount(index, weights=w)
    smooth = np.convolve(hist, np.ones(3), mode="same")
    peak = h.min() + (int(smooth.argmax()) + 0.5) * step
    n, d = m.u.astype(np.float64), -peak
    keep = np.abs(h - peak) < 4 * tol
    for _ in range(3):
        if np.count_nonzero(keep) < 3:
            break
        ww = w[keep] / w[keep].sum()
        centre = ww @ pts[keep]
        diff = (pts[keep] - centre) * np.sqrt(ww)[:, None]
        fit = np.linalg.svd(diff, full_matrices=False)[2][-1]
        n = fit if fit @ m.u >= 0 else -fit
        d = -float(n @ centre)
        r = pts @ n + d
        spread = max(robust_spread(r[keep], w[keep]), tol / 4)
        keep = np.abs(r) < 3 * spread
    if n @ m.u < 0:
        n, d = -n, -d
    return n, d


def _horizontal_surface(m: _Mesh, band_faces: np.ndarray, tol: float, seed: int
                        ) -> tuple[np.ndarray, np.ndarray] | None:
    """The floor (or ceiling) grown from a RANSAC plane on the ``band_faces``.

    The plane's inliers seed it; it takes every smooth region of leaning faces (noisy normals)
    within a band of that plane wide enough for the warp of a real floor. The band is measured
    on the scan: ``_FLOOR_K`` robust standard deviations of the band faces' heights about the
    plane. Returns ``(faces, per-face confidence)`` or None when no plane is horizontal.
    """
    n, d = _level_plane(m, band_faces, tol)
    if abs(float(n @ m.u)) < _HORIZONTAL:
        return None
    res = m.centroids @ n + d
    near = band_faces & (np.abs(res) < 6 * tol)
    spread = robust_spread(res[near], m.areas[near]) if near.any() else tol
    band = float(np.clip(_FLOOR_K * spread, 2 * tol, 8 * tol))
    seeds = band_faces & (np.abs(res) < _SEED_TOL * tol)
    cand = (np.abs(m.up_cos) > _LEANING) & (np.abs(res) < band)
    region = smooth_regions(m.pairs, cand, m.normals, _FLOOR_TURN)
    faces = _main_pieces(region, regions_touching(region, seeds, m.areas, _SEED_SHARE), m.areas,
                         res, tol)
    lean = np.clip((np.abs(m.up_cos) - _LEANING) / (_HORIZONTAL - _LEANING), 0.0, 1.0)
    off = np.clip((np.abs(res) - 2 * spread) / max(band - 2 * spread, 1e-12), 0.0, 1.0)
    conf = 0.5 + 0.5 * lean * (1.0 - off)
    return faces, conf


class _Level:
    """The local level of a surface (a warped floor): the median height of its faces in each
    square cell ``radius / 2`` wide, and under a point the median of the 5 x 5 cells around it
    (within about ``radius``): a box or a tray standing on part of that square does not move
    it, a floor warped over metres does."""

    def __init__(self, m: _Mesh, faces: np.ndarray, heights: np.ndarray, radius: float):
        side = _any_perpendicular(m.u)
        self.plane = np.stack([np.cross(m.u, side), side], axis=1)
        self.cell = max(radius / 2, 1e-12)
        idx = np.flatnonzero(faces)
        ij = np.floor(m.centroids[idx] @ self.plane / self.cell).astype(np.int64)
        self.lo = ij.min(axis=0)
        ij -= self.lo
        self.shape = ij.max(axis=0) + 1
        key = ij[:, 0] * self.shape[1] + ij[:, 1]
        order = np.lexsort((heights[idx], key))
        k_sorted, h_sorted = key[order], heights[idx][order]
        cells = np.arange(int(self.shape[0] * self.shape[1]))
        start = np.searchsorted(k_sorted, cells, side="left")
        stop = np.searchsorted(k_sorted, cells, side="right")
        mid = np.where(stop > start, h_sorted[np.minimum((start + stop) // 2, len(idx) - 1)],
                       np.nan)
        # a margin of two empty cells, so the 5 x 5 window never leaves the grid
        self.grid = np.full((self.shape[0] + 4, self.shape[1] + 4), np.nan)
        self.grid[2:-2, 2:-2] = mid.reshape(self.shape)

    def at(self, points: np.ndarray) -> np.ndarray:
        """The local level under each of ``points``; NaN where no face lies within the window."""
        import warnings

        ij = np.floor(points @ self.plane / self.cell).astype(np.int64) - self.lo
        q = np.clip(ij, 0, self.shape - 1) + 2
        window = np.stack([self.grid[q[:, 0] + a, q[:, 1] + b]
                           for a in range(-2, 3) for b in range(-2, 3)], axis=1)
        window[(np.abs(ij - (q - 2)) > 2).any(axis=1)] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # an all-NaN window: NaN
            return np.nanmedian(window, axis=1)


def _main_pieces(region: np.ndarray, faces: np.ndarray, areas: np.ndarray, res: np.ndarray,
                 tol: float) -> np.ndarray:
    """The ``faces`` of the largest region, the regions at its level, and the regions at another
    level holding at least ``_LEVEL_SHARE`` of its area (``res``: heights about the plane).

    A floor broken by fixtures is several pieces at one level; a floor on several levels is
    pieces each the size of a room's floor; a raised shower tray or a plinth is a small piece
    at its own height. A piece is at the level when its median height lies within two robust
    deviations of the largest piece's heights (at least half the tolerance): the median of many
    faces is far surer than one face.
    """
    if not faces.any():
        return faces
    idx = np.flatnonzero(faces)
    ids, inverse = np.unique(region[idx], return_inverse=True)
    piece = np.bincount(inverse, weights=areas[idx])
    main = inverse == int(piece.argmax())
    centre = weighted_median(res[idx][main], areas[idx][main])
    level = max(2 * robust_spread(res[idx][main], areas[idx][main]), tol / 2)
    height = np.array([weighted_median(res[idx][inverse == k], areas[idx][inverse == k])
                       for k in range(len(ids))])
    good = (np.abs(height - centre) <= level) | (piece >= _LEVEL_SHARE * piece.max())
    keep = np.zeros(len(faces), dtype=bool)
    keep[idx] = good[inverse]
    return keep


def label_structure(scene, up: str | None = None, seed: int = 0) -> StructureResult:
    """Label floor, ceiling and walls of ``scene`` (a :class:`lasst.scene.Scene`).

    Args:
        scene: the room; its ``frame`` (if any) says how heights map back to the file.
        up: the up axis in the scene's frame (``"+z"``...); None detects it.
        seed: seed of the RANSAC fits (the result is reproducible).

    Raises:
        ValueError: when no floor plane can be found (the mesh is not a room).
    """
    # A mesh cut into one piece per annotated object (3RScan's) repeats the vertices along the
    # cuts; welded, its surfaces join as they do in the room and no cut steers a region.
    v, weld = np.unique(scene.vertices, axis=0, return_inverse=True)
    weld = weld.reshape(-1)
    f = weld[scene.faces]
    normals, areas, centroids = face_geometry(v, f)
    if up is not None:
        axis, how = parse_axis(up), "given"
    elif scene.frame is not None:
        # the loader turned the scene z up, by what the file said or a given axis
        axis, how = "+z", scene.frame.how
    elif (said := convention_up(scene.source)) is not None:
        axis, how = said
    else:
        found: UpAxis = detect_up_axis(v, f)
        axis = found.axis
        how = "geometry (scores x %.3f, y %.3f, z %.3f)" % found.scores
    u = np.asarray(AXIS_VECTORS[axis])
    height = v @ u
    h0, h1 = float(height.min()), float(height.max())
    span = h1 - h0
    if span <= 0:
        raise ValueError(f"{scene.source}: the mesh is flat along its up axis {axis}; it is not a room")
    tol = 0.01 * span
    m = _Mesh(v, f, normals, areas, centroids, u, normals @ u, centroids @ u, face_pairs(f))
    face_class = np.zeros(len(f), dtype=np.int64)
    face_conf = np.zeros(len(f))

    horizontal = np.abs(m.up_cos) > _HORIZONTAL
    low = horizontal & (m.face_h < h0 + _BAND * span)
    if np.count_nonzero(low) < 3:
        raise ValueError(f"{scene.source}: no floor found: no horizontal faces at the bottom of "
                         f"the mesh along its up axis {axis}")
    found_floor = _horizontal_surface(m, low, tol, seed)
    if found_floor is None:
        # no plane fits: the lowest horizontal faces' median height is the floor
        floor_h = float(np.median(m.face_h[low]))
        floor = low & (np.abs(m.face_h - floor_h) < tol)
        fconf = np.full(len(f), 0.5)
    else:
        floor, fconf = found_floor
        floor_h = float(np.median(m.face_h[floor])) if floor.any() else h0
    face_class[floor] = FLOOR
    face_conf[floor] = fconf[floor]
    floor_area = float(areas[floor].sum())

    ceiling_h = None
    # what faces down in the top third of the room: a ceiling, stepped or lowered in parts, the
    # highest of them no longer the scan's top (a skylight, a slanted part)
    high = horizontal & (m.up_cos < 0) & (m.face_h > floor_h + _CEILING_FROM * (h1 - floor_h))
    high &= ~floor
    if np.count_nonzero(high) >= 3 and areas[high].sum() >= _CEILING_SHARE * floor_area:
        found_ceiling = _horizontal_surface(m, high, tol, seed + 1)
        if found_ceiling is not None:
            ceiling, cconf = found_ceiling
            ceiling &= face_class == 0
            if areas[ceiling].sum() >= _CEILING_SHARE * floor_area:
                face_class[ceiling] = CEILING
                face_conf[ceiling] = cconf[ceiling]
                ceiling_h = float(np.median(m.face_h[ceiling]))
    # walls reach towards the top of what is scanned: a ceiling lowered in part (a bulkhead, a
    # slanted part) is below the walls' tops
    top = h1

    walls = find_walls(m, face_class, face_conf, floor, floor_h, top, tol, seed)
    # a tray or a box top taken off the floor stays off it at the vertex step too
    off_floor = np.zeros(len(v), dtype=bool)
    off_floor[f[_trays_and_boxes(m, face_class, face_conf, tol)].reshape(-1)] = True
    others = _pieces_of_others(scene.faces, len(scene.vertices), areas, face_class, face_conf)
    labels, confidence = _vertex_vote(len(v), f, areas, face_class, face_conf,
                                      (0, WALL, FLOOR, CEILING))
    _floor_by_height(m, labels, confidence, floor & (face_class == FLOOR), tol, off_floor)
    labels, confidence = _copies_by_own_faces(scene.faces, weld, areas, face_class, face_conf,
                                              labels, confidence, others)
    _floor_off_pieces(scene.faces, areas, labels, confidence)

    rotation = np.eye(3) if scene.frame is None else scene.frame.rotation
    up_in = rotation @ u
    input_axis = _axis_name(up_in)
    up_vec = np.asarray(AXIS_VECTORS[input_axis])
    sign = float(up_in @ up_vec)
    floor_in = sign * floor_h
    ceiling_in = None if ceiling_h is None else sign * ceiling_h
    return StructureResult(labels=labels, confidence=confidence, up=u, up_axis=input_axis,
                           up_how=how, floor_height=floor_in, ceiling_height=ceiling_in,
                           walls=walls)


def _face_components(m: _Mesh, members: np.ndarray) -> np.ndarray:
    """Per face the id of its connected piece among the ``members`` faces (edge-joined)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a, b = m.pairs[:, 0], m.pairs[:, 1]
    keep = members[a] & members[b]
    n = len(members)
    graph = coo_matrix((np.ones(int(keep.sum())), (a[keep], b[keep])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _trays_and_boxes(m: _Mesh, face_class: np.ndarray, face_conf: np.ndarray,
                     tol: float) -> np.ndarray:
    """Take off the floor (in place) what is grown into it but stands on it; returns those faces.

    Measured against the floor's local level (:class:`_Level`) in the floor's roughness
    (``sigma``: the robust spread of its faces about that level), a face more than
    ``_RAISED_K`` roughnesses above the level is raised. Two things a floor grows into are then
    told apart from the floor:

    - a shower tray (or any basin): a piece of the floor at its level that reaches the rest only
      over a low raised rim (below ``_RIM_TOP`` tolerances) running along at least
      ``_RIM_SHARE`` of its outline (a door sill runs along little of the next room's);
    - a box, a mat or a plinth: a raised piece of it that the floor lies below on most of its
      outline (``_RING_SHARE``; a step's edge has the floor below it on one side only).

    Either must cover ``_BASIN_SHARE`` of the main floor piece (a tray is several percent of a
    bathroom's floor; the bumps a mesh leaves where a chair's foot meets the floor are far
    smaller) and less than ``_LEVEL_SHARE`` of it (a floor level of its own).
    """
    floor = face_class == FLOOR
    drop = np.zeros(len(floor), dtype=bool)
    if np.count_nonzero(floor) < 8:
        return drop
    off = m.face_h - _Level(m, floor, m.face_h, _LOCAL_R * tol).at(m.centroids)
    known = ~np.isnan(off)
    sigma = robust_spread(off[floor & known], m.areas[floor & known])
    raised = known & (off > _RAISED_K * sigma)
    low = floor & known & ~raised
    if not low.any():
        return drop
    piece = _face_components(m, low)
    area = np.bincount(piece[low], weights=m.areas[low], minlength=len(floor))
    main = int(area.argmax())
    least, most = _BASIN_SHARE * area[main], _LEVEL_SHARE * area[main]
    # trays: joined to the main piece through low pieces and a low rim, not at the floor level
    rim = known & raised & (off < _RIM_TOP * tol) & ((face_class == 0) | floor)
    over_rim = _face_components(m, low | rim)
    main_over_rim = over_rim[np.flatnonzero(low & (piece == main))[0]]
    a, b = m.pairs[:, 0], m.pairs[:, 1]
    for p in np.unique(piece[low]):
        if p == main or not least <= area[p] < most:
            continue
        faces = low & (piece == p)
        if over_rim[np.flatnonzero(faces)[0]] != main_over_rim:
            continue
        edge = faces[a] ^ faces[b]
        outline = np.where(faces[a[edge]], b[edge], a[edge])
        # a tray's rim runs along much of its outline; a sill along little of a room's
        if np.mean(rim[outline]) >= _RIM_SHARE:
            drop |= faces
    # boxes: raised pieces of the floor with the floor below most of their outline
    high = floor & raised
    if high.any():
        block = _face_components(m, high)
        block_area = np.bincount(block[high], weights=m.areas[high], minlength=len(floor))
        for k in np.flatnonzero((block_area >= least) & (block_area < most)):
            faces = high & (block == k)
            top = weighted_median(m.face_h[faces], m.areas[faces])
            edge = (faces[a] & low[b]) | (faces[b] & low[a])
            ring = np.unique(np.where(faces[a[edge]], b[edge], a[edge]))
            if len(ring) and np.mean(m.face_h[ring] < top - _RAISED_K * sigma) >= _RING_SHARE:
                drop |= faces
    face_class[drop] = 0
    face_conf[drop] = 0
    return drop


def _pieces_of_others(faces: np.ndarray, n_vertices: int, areas: np.ndarray,
                      face_class: np.ndarray, face_conf: np.ndarray) -> np.ndarray:
    """Take off the floor (in place) its faces on pieces of a cut mesh that are something
    else's; returns every face of those pieces.

    A mesh cut into one piece per object (3RScan's: the pieces share positions along the cuts,
    not vertices) is welded before the floor is grown, so the floor grows across a cut into the
    first rows of faces of a toilet, a bath or a cabinet standing on it, which lean as they
    rise. A piece is the floor's when the floor covers ``_PIECE_SHARE`` of its area or more, or
    when it holds that share of the floor's area (an uncut room is one piece); the floor's
    faces on any other piece are that piece's, and no face of it counts as floor by height
    where the cut's copies of a vertex vote (:func:`_copies_by_own_faces`).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    piece = connected_components(graph, directed=False)[1][faces[:, 0]]
    floor = face_class == FLOOR
    total = np.bincount(piece, weights=areas)
    on_floor = np.bincount(piece, weights=np.where(floor, areas, 0.0), minlength=len(total))
    floors = (on_floor >= _PIECE_SHARE * np.maximum(total, 1e-30)) | \
        (on_floor >= _PIECE_SHARE * max(float(on_floor.sum()), 1e-30))
    # a piece the floor does not reach at all (a scrap of floor cut off by the annotation) is
    # left to the height rule
    others = (~floors & (on_floor > 0))[piece]
    face_class[floor & others] = 0
    face_conf[floor & others] = 0
    return others


def _floor_off_pieces(faces: np.ndarray, areas: np.ndarray, labels: np.ndarray,
                      confidence: np.ndarray) -> None:
    """Per vertex, in place: the floor's vertices on a piece of a cut mesh that the floor
    covers less than ``_PIECE_SHARE`` of (by the surface its vertices stand for) are that
    piece's: the bottom row of a toilet's, a curtain's or a cabinet's vertices lies at the
    floor's height, a scrap of floor cut off by itself lies there all over. A piece holding
    that share of all the floor's surface (an uncut room is one piece) keeps its floor."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(labels)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    piece = connected_components(graph, directed=False)[1]
    w = np.zeros(n)
    for j in range(3):
        np.add.at(w, faces[:, j], areas / 3.0)
    floor = labels == FLOOR
    total = np.bincount(piece, weights=w)
    on_floor = np.bincount(piece, weights=np.where(floor, w, 0.0), minlength=len(total))
    keep = (on_floor >= _PIECE_SHARE * np.maximum(total, 1e-30)) | \
        (on_floor >= _PIECE_SHARE * max(float(on_floor.sum()), 1e-30))
    off = floor & ~keep[piece]
    labels[off] = 0
    confidence[off] = 0.5   # at the floor's height, on something else's piece: unsure


def _copies_by_own_faces(faces: np.ndarray, weld: np.ndarray, areas: np.ndarray,
                         face_class: np.ndarray, face_conf: np.ndarray, labels: np.ndarray,
                         confidence: np.ndarray, others: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex of the mesh as given: the welded vertex's label, except where the mesh is cut
    (one position, several vertices): each copy takes the vote of its own faces, so the floor's
    side of a cut between the floor and a toilet is floor and the toilet's side is not. A face
    all of whose welded vertices are floor counts as floor there (the floor by height)."""
    count = np.bincount(weld, minlength=len(labels))
    out, conf = labels[weld], confidence[weld]
    cut = count[weld] > 1
    if not cut.any():
        return out, conf
    welded = weld[faces]
    by_height = (face_class == 0) & ~others & (labels[welded] == FLOOR).all(axis=1)
    own_class = np.where(by_height, FLOOR, face_class)
    own_conf = np.where(by_height, confidence[welded].min(axis=1), face_conf)
    own, own_sure = _vertex_vote(len(weld), faces, areas, own_class, own_conf,
                                 (0, WALL, FLOOR, CEILING))
    out[cut], conf[cut] = own[cut], own_sure[cut]
    return out, conf


def _floor_by_height(m: _Mesh, labels: np.ndarray, confidence: np.ndarray, floor: np.ndarray,
                     tol: float, off_floor: np.ndarray) -> None:
    """Per vertex: an unlabelled vertex at the height of the floor around it is floor.

    Scanner noise tilts many small floor triangles far from horizontal, and a warped floor is
    no one plane: a vertex is measured against the floor's local level (:class:`_Level`, over
    ``_LOCAL_R`` tolerances), and may lie above it by ``_OPEN_K`` times the floor's roughness
    (the robust spread of its faces about that level, measured on the scan: a few millimetres
    on a fine ScanNet mesh, about a centimetre on a coarse 3RScan one); within ``_SEAM``
    tolerances of a wall, where a scan rounds the corner between floor and wall, by ``_SEAM_K``
    times. The bottom edge of a box, a bath mat or a tray rim stands higher than that.
    """
    from scipy.spatial import cKDTree

    if np.count_nonzero(floor) < 8:
        return
    ground = m.centroids[floor]
    side = _any_perpendicular(m.u)
    plane = np.stack([np.cross(m.u, side), side], axis=1)
    tree = cKDTree(ground @ plane)
    h_floor = ground @ m.u
    level = _Level(m, floor, m.face_h, _LOCAL_R * tol)
    at_faces = level.at(m.centroids[floor])
    known = ~np.isnan(at_faces)
    # a noiseless model (no scan) still gets a band to measure against
    sigma = max(robust_spread((h_floor - at_faces)[known], m.areas[floor][known]), 1e-3 * tol)
    k = min(8, len(ground))
    free = (labels == 0) & ~off_floor
    heights = m.v[free] @ m.u
    idx = np.flatnonzero(free)[heights < h_floor.max() + _SEAM_K * sigma]
    dist, near = tree.query(m.v[idx] @ plane, k=k)
    reach = np.median(dist, axis=1) < 10 * max(float(np.median(np.sqrt(m.areas[floor]))), 1e-12)
    # the level of the cells around a vertex, else (at the floor's edge) its nearest faces'
    local = level.at(m.v[idx])
    local = np.where(np.isnan(local), np.median(h_floor[near], axis=1), local)
    off = m.v[idx] @ m.u - local
    limit = np.full(len(idx), _OPEN_K * sigma)
    wall_v = np.flatnonzero(labels == WALL)
    if len(wall_v):
        to_wall, _ = cKDTree(m.v[wall_v] @ plane).query(m.v[idx] @ plane)
        limit[to_wall < _SEAM * tol] = _SEAM_K * sigma
    # below the floor lies nothing of the room: what a scan shows there (reflections, holes
    # closed under it) hangs from the floor's own surface
    ok = reach & (off < limit)
    take = np.zeros(len(labels), dtype=bool)
    take[idx[ok]] = True
    # only what the floor's own surface reaches: the bottom rim of a box standing on the floor
    # is at floor height but is the box's
    take = _connected_to(m.f, take, labels == FLOOR)
    sure = np.zeros(len(labels))
    sure[idx] = 0.5 + 0.25 * np.clip(1.0 - np.abs(off) / limit, 0.0, 1.0)
    labels[take] = FLOOR
    confidence[take] = sure[take]


def _connected_to(faces: np.ndarray, cand: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """The ``cand`` vertices joined to an ``anchor`` vertex through mesh edges between
    ``cand`` or ``anchor`` vertices."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(cand)
    inside = cand | anchor
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = e[inside[e[:, 0]] & inside[e[:, 1]]]
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    anchored = np.zeros(int(comp.max()) + 1, dtype=bool)
    anchored[comp[anchor]] = True
    return cand & anchored[comp]


def _any_perpendicular(u: np.ndarray) -> np.ndarray:
    other = np.eye(3)[int(np.argmin(np.abs(u)))]
    p = np.cross(u, other)
    return p / np.linalg.norm(p)
