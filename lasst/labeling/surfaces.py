"""Tools of the structure labeller: area samples, RANSAC planes, noise estimates, smooth regions.

Kept apart from :mod:`lasst.labeling.structure` (which decides what is floor, wall, ceiling) so
each stays readable; nothing here knows about rooms.
"""

from __future__ import annotations

import numpy as np

_RANSAC_HYPOTHESES = 500   # planes tried, in batches
_RANSAC_BATCH = 50


def surface_samples(vertices: np.ndarray, faces: np.ndarray, areas: np.ndarray,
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
        # written out rather than a matrix product: a threaded BLAS call on a (k, 3) x (3, 50)
        # product costs several times its arithmetic, and this runs hundreds of times
        dist = (points[:, :1] * normals[:, 0] + points[:, 1:2] * normals[:, 1]
                + points[:, 2:] * normals[:, 2] + offsets)
        counts = (np.abs(dist) < band).sum(axis=0)
        k = int(counts.argmax())
        if counts[k] > best_count:
            best_count, best = int(counts[k]), (normals[k], float(offsets[k]))
    return best


def ransac_plane(points: np.ndarray, tol: float, seed: int) -> tuple[np.ndarray, float]:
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


def robust_spread(values: np.ndarray, weights: np.ndarray | None = None) -> float:
    """The standard deviation a Gaussian would have, from the (weighted) median absolute
    deviation: a spread that clutter in the tails does not inflate."""
    if len(values) == 0:
        return 0.0
    centre = weighted_median(values, weights)
    return 1.4826 * weighted_median(np.abs(values - centre), weights)


def weighted_median(values: np.ndarray, weights: np.ndarray | None = None) -> float:
    if weights is None:
        return float(np.median(values))
    order = np.argsort(values)
    cum = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cum, 0.5 * cum[-1])])


def face_pairs(faces: np.ndarray) -> np.ndarray:
    """``(k, 2)`` pairs of faces sharing an edge (an edge of more than two faces joins them in a
    chain, which connects them all the same)."""
    m = len(faces)
    if m == 0:
        return np.zeros((0, 2), dtype=np.int64)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    owner = np.tile(np.arange(m, dtype=np.int64), 3)
    key = edges[:, 0].astype(np.int64) * (int(faces.max()) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = key[1:] == key[:-1]
    pairs = np.stack([owner[:-1][same], owner[1:][same]], axis=1)
    return pairs[pairs[:, 0] != pairs[:, 1]]


def smooth_regions(pairs: np.ndarray, members: np.ndarray, normals: np.ndarray,
                   max_turn_cos: float) -> np.ndarray:
    """Connected regions of the ``members`` faces, joined across edges where the surface turns
    by less than the angle whose cosine is ``max_turn_cos``; ``(m,)`` region ids, -1 for faces
    that are not members."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(members)
    a, b = pairs[:, 0], pairs[:, 1]
    keep = members[a] & members[b] & (np.einsum("ij,ij->i", normals[a], normals[b]) > max_turn_cos)
    graph = coo_matrix((np.ones(int(keep.sum())), (a[keep], b[keep])), shape=(m, m))
    _, region = connected_components(graph, directed=False)
    return np.where(members, region, -1)


def regions_touching(region: np.ndarray, seeds: np.ndarray, areas: np.ndarray,
                     min_share: float) -> np.ndarray:
    """Faces of the regions at least ``min_share`` of whose area is ``seeds`` faces, or whose
    seed area is at least ``min_share`` of all seed area: the smooth surfaces a plane fit
    started."""
    inside = region >= 0
    if not inside.any():
        return np.zeros(len(region), dtype=bool)
    count = int(region[inside].max()) + 1
    total = np.bincount(region[inside], weights=areas[inside], minlength=count)
    seeded = np.bincount(region[inside & seeds], weights=areas[inside & seeds], minlength=count)
    all_seed = max(float(seeded.sum()), 1e-30)
    good = (seeded >= min_share * np.maximum(total, 1e-30)) | (seeded >= min_share * all_seed)
    good &= seeded > 0
    return inside & good[np.where(inside, region, 0)]
