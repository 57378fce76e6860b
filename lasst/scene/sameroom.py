"""Whether a mesh made by other code is a result of a given room: the same surface, any topology.

A method other than lasst may remesh, displace, decimate or re-texture a room, so vertices and
faces say nothing; the surfaces must coincide. The figure is the 95th percentile of the
distance from points of one surface to the other, taken both ways (the result's vertices to the
scene's surface, the scene's vertices to the result's: a crop of the room fails the second) and
the larger kept, as a fraction of the scene's bounding-box diagonal.

Measured on the real scans of ``../shared/scans`` (ScanNet scene0470_00 and scene0000_00, three
3RScan bathrooms, the phone scan), as fractions of the diagonal: the same room remeshed by
vertex clustering (5-20 cm cells) 0.002-0.007, subdivided 0.0015, displaced along the normals
by a smooth field of 1 % / 2 % / 3 % of the diagonal 0.006 / 0.012 / 0.016-0.020; the room
mirrored about its centre 0.055-0.16, turned to another up axis 0.4, centred at the origin 0.42,
another room 1.2 (with scales 100x and 0.01x far beyond). :data:`TOLERANCE` sits between them.

Distances to a surface are measured to a dense sample of it (its vertices and points spread by
area), found with a k-d tree; the sample's spacing (about a centimetre on a room) is far below
the tolerance. Queries stop looking beyond a fifth of the diagonal, which is where a failing
result's distance is reported as "more than".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lasst.gravity import rotation_to_z_up

#: The largest 95th-percentile surface distance of a result, as a fraction of its scene's
#: diagonal (see the module's docstring for the measurements it sits between).
TOLERANCE = 0.03
#: Points sampled on a surface besides its vertices, and at most this many queried per side.
SURFACE_SAMPLES = 200_000
QUERY_POINTS = 30_000
#: Points queried for a result far from the room, and for each transform tried on a failing one.
FAR_POINTS = 2_000
_SEED = 20261224


@dataclass(frozen=True)
class RoomMatch:
    """How far a result's surface lies from its scene's.

    Attributes:
        distance: the larger 95th-percentile distance of the two directions, scene units.
        tolerance: the largest distance accepted, scene units.
        diagonal: the scene's bounding-box diagonal, scene units.
        cause: for a result that fails, what transform of it would pass (None: none found).
    """

    distance: float
    tolerance: float
    diagonal: float
    cause: str | None = None

    @property
    def passed(self) -> bool:
        return bool(self.distance <= self.tolerance)

    @property
    def fraction(self) -> float:
        return float(self.distance / self.diagonal) if self.diagonal > 0 else float("inf")

    def sentence(self) -> str:
        """One sentence for a refusal: the figure measured, the tolerance and the likely cause."""
        measured = f"{self.distance:.3g} ({100 * self.fraction:.1f} % of the scene's diagonal)"
        why = (f"; it matches the scene when {self.cause}" if self.cause else
               "; no turn, scale, shift or mirror of it matches: it looks like another room")
        return (f"the result is not this scene's room: 95 % of its surface lies within "
                f"{measured} of the scene's, beyond the tolerance of {self.tolerance:.3g} "
                f"({100 * TOLERANCE:.0f} % of it){why}")


def _points_on(vertices: np.ndarray, faces: np.ndarray, n: int, rng) -> np.ndarray:
    tri = vertices[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not area.sum() > 0:
        return vertices
    pick = rng.choice(len(faces), size=n, p=area / area.sum())
    r = rng.random((n, 2))
    flip = r.sum(axis=1) > 1
    r[flip] = 1 - r[flip]
    t = tri[pick]
    samples = t[:, 0] + r[:, :1] * (t[:, 1] - t[:, 0]) + r[:, 1:] * (t[:, 2] - t[:, 0])
    return np.vstack([vertices, samples])


class Surface:
    """A mesh's surface, ready for distance queries."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise ValueError(f"vertices must have shape (n, 3) with n > 0, got {v.shape}")
        self.vertices = v
        self.low, self.high = v.min(axis=0), v.max(axis=0)
        self.centre = (self.low + self.high) / 2
        self.diagonal = float(np.linalg.norm(self.high - self.low))
        rng = np.random.default_rng(_SEED)
        self.tree = cKDTree(_points_on(v, f, SURFACE_SAMPLES, rng) if len(f) else v)
        self.queried = self.subsample(v)

    @staticmethod
    def subsample(points: np.ndarray, at_most: int = QUERY_POINTS) -> np.ndarray:
        if len(points) <= at_most:
            return points
        rng = np.random.default_rng(_SEED)
        return points[rng.choice(len(points), size=at_most, replace=False)]

    def p95(self, points: np.ndarray, limit: float = np.inf, at_most: int = QUERY_POINTS
            ) -> float:
        """95th percentile of the distance from ``points`` to this surface (inf past ``limit``)."""
        d, _ = self.tree.query(self.subsample(points, at_most), distance_upper_bound=limit)
        # The nearest rank, not an interpolation: distances past the limit are infinite.
        return float(np.sort(d)[max(0, int(np.ceil(0.95 * len(d))) - 1)])


def _distance(scene: Surface, result_vertices: np.ndarray, result_faces: np.ndarray,
              accepted: float) -> float:
    """Both directions' 95th percentile, the larger. A few points first, without a bound: a
    result far from the room is measured by them (a far query is slow); a near one is measured
    on many, bounded a little beyond the tolerance."""
    quick = scene.p95(result_vertices, at_most=FAR_POINTS)
    if quick > 2 * accepted:
        return quick
    bound = 4 * accepted
    one = scene.p95(result_vertices, bound)
    if not np.isfinite(one):
        return quick
    result = Surface(result_vertices, result_faces)
    two = result.p95(scene.queried, bound)
    if not np.isfinite(two):
        two = result.p95(scene.queried, at_most=FAR_POINTS)
    return max(one, two)


def _candidates(scene: Surface, v: np.ndarray):
    """(what it says, transformed vertices) of each usual mistake of an exporter."""
    centre = (v.min(axis=0) + v.max(axis=0)) / 2
    for factor, unit in ((0.01, "centimetres"), (0.001, "millimetres"), (0.0254, "inches"),
                         (100.0, "metres as hundredths"), (1000.0, "metres as thousandths")):
        yield f"scaled by {factor:g} (it was written in {unit}: a unit scale)", v * factor
    for axis in ("+x", "-x", "+y", "-y", "-z"):
        turn = rotation_to_z_up(axis)
        yield f"turned so that its {axis} axis is up (another up axis)", v @ turn.T
    shift = scene.centre - centre
    if np.linalg.norm(shift) > TOLERANCE * scene.diagonal:
        yield "moved back from the origin (a centred copy)", v + shift
    for i, name in enumerate("xyz"):
        m = v.copy()
        m[:, i] = 2 * scene.centre[i] - m[:, i]
        yield f"mirrored along {name} (a mirrored copy)", m


def match_room(scene_vertices: np.ndarray, scene_faces: np.ndarray,
               result_vertices: np.ndarray, result_faces: np.ndarray,
               tolerance: float = TOLERANCE, scene: Surface | None = None) -> RoomMatch:
    """How far the result's surface lies from the scene's (both in the scene's frame).

    ``scene``: the scene's :class:`Surface` when it was built already (several results of one
    room). A result that fails is tried under the usual exporter mistakes (a unit scale, another
    up axis, a copy centred at the origin, a mirror) and the first that passes is its ``cause``.
    """
    if not 0 < tolerance < 1:
        raise ValueError(f"tolerance is a fraction of the diagonal in (0, 1), got {tolerance!r}")
    surface = scene if scene is not None else Surface(scene_vertices, scene_faces)
    rv = np.asarray(result_vertices, dtype=np.float64)
    accepted = tolerance * surface.diagonal
    distance = _distance(surface, rv, result_faces, accepted)
    cause = None
    if not distance <= accepted:
        for what, moved in _candidates(surface, rv):
            # Both ways: a copy shrunk to a blob lies near some wall, yet covers no room.
            if (surface.p95(moved, 2 * accepted, at_most=FAR_POINTS) <= accepted
                    and _distance(surface, moved, result_faces, accepted) <= accepted):
                cause = what
                break
    return RoomMatch(distance=distance, tolerance=accepted, diagonal=surface.diagonal,
                     cause=cause)
