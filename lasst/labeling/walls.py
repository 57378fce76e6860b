"""Walls: the vertical planes that bound the room (see :mod:`lasst.labeling.structure`, step 4).

A room's walls are its boundary seen from inside. Cabinets, wardrobes, refrigerators, doors
standing open and the backs of furniture are vertical and planar too; what tells them apart is
measured on the scan: a wall spans most of the floor-to-top height, has at most a little of the
floor beyond it, reaches the top of what is scanned above and behind it (furniture stands in
front of a wall that goes on above it), and has no parallel plane standing behind it on a
surface of its own; it is flat, where a curtain hanging in front of a wall folds (its normals
turn from the plane several times as far as the floor's turn from up, this scan's noise on a
flat surface). Every distance is in the scan's tolerance (1 % of its floor-to-top height) or a
share of that height; every angle a multiple of the floor's.
"""

from __future__ import annotations

import numpy as np

from lasst.labeling.surfaces import (ransac_plane, regions_touching, robust_spread, smooth_regions,
                                     surface_samples)

WALL = 1
_SEED_SHARE = 0.2    # a smooth region joins a wall when this share of its area is plane inliers
_VERTICAL = 0.25     # |cos| below which a face is part of a wall candidate
_STEEP = 0.75        # |cos| below which a noisy face can still be part of a wall
_FLOOR_BEYOND = 0.15  # a wall has at most this fraction of the floor's area behind it (a doorway)
_MAX_PLANES = 40
_LEAST_NOISE = np.radians(1.0)  # the least noise a scan's floor is taken to have
_CRUMPLED = 2.25    # a wall plane's normals stray at most this many times as far as the floor's
_PATCH = 24         # faces around a wall face over which its surface's folds are measured
_FOLDED = 5.0       # ... and there at most this many times as far as the floor's
_BEHIND = 0.3       # of the floor-to-top height: how deep behind a plane a wall above it may stand
_TOP_GAP = 0.1      # of the floor-to-top height: how far below the local top a wall may stop
_SAMPLES = 4000      # area samples each RANSAC fit runs on
_WALL_BAND = 5       # tolerances: the widest band a wall takes about its planes (a bend)


def _outermost(m, planes: list, rise: float, tol: float, surface: np.ndarray) -> list:
    """The planes with no other, parallel and overlapping, standing behind them (by more than the
    tolerance, less than half the floor-to-top height) on a surface of its own: the
    back of a sofa and the side of a lamp lined up a few centimetres in front of a wall pass
    every other test of a wall. Planes fitted to one bent wall lie a few centimetres apart
    too, but on one smooth surface (``surface``: region id per face, -1 outside any)."""
    keep = []
    for i, (n, d, inl) in enumerate(planes):
        along = np.cross(m.u, n)
        own = m.centroids[inl] @ along
        lo, hi = float(own.min()), float(own.max())
        mine = set(np.unique(surface[inl]).tolist()) - {-1}
        hidden = False
        for j, (n2, d2, inl2) in enumerate(planes):
            if i == j or float(n @ n2) < 0.95:
                continue
            behind = float(np.median(m.centroids[inl2] @ n + d))
            if not -0.5 * rise < behind < -tol:
                continue
            if mine & set(np.unique(surface[inl2]).tolist()):
                continue
            span2 = m.centroids[inl2] @ along
            overlap = min(hi, float(span2.max())) - max(lo, float(span2.min()))
            if overlap > 0.5 * (hi - lo):
                hidden = True
                break
        if not hidden:
            keep.append(planes[i])
    return keep


def find_walls(m, face_class: np.ndarray, face_conf: np.ndarray, floor: np.ndarray,
                floor_h: float, top: float, tol: float, seed: int) -> int:
    """Label the walls in ``face_class`` (in place); returns how many wall planes were found.

    RANSAC planes are fitted one after another on the near-vertical faces (each fit removes its
    inliers). A plane is a wall when it is vertical, spans half the floor-to-top height and a
    quarter of it in width, and bounds the floor: at most 15 % of the floor's area lies beyond
    it, and the floor comes near it. Geometry scanned through a door or window beyond a wall
    does not count against it; the front of a wardrobe, with floor on both sides, fails. Each
    wall then takes the smooth regions of steep faces near its plane that its inliers touch
    (walls bend slightly and their normals are noisy; a picture hung in front of a wall is its
    own surface and stays off it).
    """
    pool = (np.abs(m.up_cos) < _VERTICAL) & (face_class == 0)
    vertical_area = float(m.areas[pool].sum())
    floor_pts = m.centroids[floor]
    floor_w = m.areas[floor]
    floor_total = max(float(floor_w.sum()), 1e-30)
    rise = top - floor_h
    # how far a flat surface's normals stray in this scan: measured on its floor
    floor_misalignment = float(np.arccos(np.clip(np.abs(m.up_cos[floor]), 0, 1)) @ floor_w) \
        / floor_total if len(floor_pts) else np.pi / 2
    # a mesh without noise (a model, not a scan) still has its corners and its rounding
    floor_misalignment = max(floor_misalignment, _LEAST_NOISE)
    planes, seeds = [], np.zeros(len(m.f), dtype=bool)
    for i in range(_MAX_PLANES):
        # what is left is furniture sides and clutter once most of the vertical area is gone
        if np.count_nonzero(pool) < 10 or m.areas[pool].sum() <= 0.05 * vertical_area:
            break
        wn, wd = ransac_plane(surface_samples(m.v, m.f[pool], m.areas[pool], _SAMPLES,
                                              seed + 2 + i), tol, seed + 2 + i)
        dist = m.centroids @ wn + wd
        near = pool & (np.abs(dist) < tol)
        corners = np.abs(m.v[m.f[near]] @ wn + wd).max(axis=1) < tol
        inliers = np.zeros(len(m.f), dtype=bool)
        inliers[np.flatnonzero(near)[corners]] = True
        pool &= ~near
        if not inliers.any() or abs(float(wn @ m.u)) > _VERTICAL:
            continue
        corner_h = m.v[m.f[inliers]].reshape(-1, 3) @ m.u
        if corner_h.max() - corner_h.min() < 0.5 * rise:
            continue
        along = np.cross(m.u, wn)
        width = m.v[m.f[inliers]].reshape(-1, 3) @ along
        if width.max() - width.min() < 0.25 * rise:
            continue
        if len(floor_pts):
            side = floor_pts @ wn + wd
            if np.median(side) < 0:
                wn, wd, side = -wn, -wd, -side
            beyond = float(floor_w[side < -2 * tol].sum()) / floor_total
            if beyond > _FLOOR_BEYOND or float(np.abs(side).min()) > 0.25 * rise:
                continue
        if not _reaches_top(m, wn, wd, corner_h, width, rise, tol):
            continue
        if _misalignment(m, wn, wd, inliers, tol) > _CRUMPLED * floor_misalignment:
            continue
        planes.append((wn, wd, inliers))
    steep = (np.abs(m.up_cos) < _STEEP) & (face_class == 0)
    planes = _outermost(m, planes, rise, tol, smooth_regions(m.pairs, steep, m.normals, 0.5))
    if not planes:
        return 0
    for _, _, inliers in planes:
        seeds |= inliers
    all_dist = np.abs(np.stack([m.centroids @ n + d for n, d, _ in planes]))
    nearest = np.argmin(all_dist, axis=0)
    dist = all_dist[nearest, np.arange(len(m.f))]
    near_seed = seeds
    spread = robust_spread(dist[near_seed], m.areas[near_seed])
    band = float(np.clip(4 * spread, 2 * tol, _WALL_BAND * tol))
    cand = (np.abs(m.up_cos) < _STEEP) & (face_class == 0) & (dist < band)
    region = smooth_regions(m.pairs, cand, m.normals, 0.0)
    wall = regions_touching(region, seeds, m.areas, _SEED_SHARE)
    folds = _folds(m, wall, np.stack([n for n, _, _ in planes])[nearest])
    fold_limit = _FOLDED * floor_misalignment
    wall &= folds <= fold_limit
    lean = np.clip((_STEEP - np.abs(m.up_cos)) / (_STEEP - _VERTICAL), 0.0, 1.0)
    off = np.clip((dist - 2 * spread) / max(band - 2 * spread, 1e-12), 0.0, 1.0)
    face_class[wall] = WALL
    # sure up to the folds a wall plane may have, unsure towards those of a curtain
    plain = _CRUMPLED * floor_misalignment
    flat = 1.0 - np.clip((folds - plain) / max(fold_limit - plain, 1e-12), 0.0, 1.0)
    face_conf[wall] = (0.5 + 0.5 * lean * (1.0 - off) * flat)[wall]
    return len(planes)


def _folds(m, faces: np.ndarray, plane_normals: np.ndarray) -> np.ndarray:
    """Per face of ``faces`` (0 elsewhere) the mean angle, in radians, by which the normals of
    its neighbourhood (the ``_PATCH`` nearest of ``faces``) turn from their wall's plane: near
    the floor's noise on a wall, several times it on the folds of a curtain hanging in front
    of one."""
    from scipy.spatial import cKDTree

    idx = np.flatnonzero(faces)
    out = np.zeros(len(faces))
    if len(idx) < 2:
        return out
    angle = np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", m.normals[idx],
                                                 plane_normals[idx])), 0.0, 1.0))
    k = min(_PATCH, len(idx))
    _, near = cKDTree(m.centroids[idx]).query(m.centroids[idx], k=k)
    w = m.areas[idx][near]
    local = (angle[near] * w).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-30)
    out[idx] = local
    return out


def _misalignment(m, n: np.ndarray, d: float, inliers: np.ndarray, tol: float) -> float:
    """One minus the area-weighted mean ``|cos|`` between ``n`` and the normals of the steep
    faces within ``_WALL_BAND`` tolerances of the plane, over its width: near the floor's for a
    wall; several times it for a curtain, whose folds turn its faces one way and another."""
    along = np.cross(m.u, n)
    pos = m.centroids @ along
    width = m.v[m.f[inliers]].reshape(-1, 3) @ along
    zone = (np.abs(m.centroids @ n + d) < tol) & (np.abs(m.up_cos) < _STEEP)
    zone &= (pos > float(width.min())) & (pos < float(width.max()))
    w = m.areas[zone]
    if w.sum() <= 0:
        return 1.0
    return float(np.arccos(np.clip(np.abs(m.normals[zone] @ n), 0, 1)) @ w) / float(w.sum())


def _reaches_top(m, n: np.ndarray, d: float, corner_h: np.ndarray, width: np.ndarray,
                 rise: float, tol: float) -> bool:
    """Whether a vertical plane (``n`` towards the floor) reaches the top of what is scanned
    above and behind it, as a wall does, rather than being the front of something standing in
    the room: a cabinet, a wardrobe, a refrigerator or a door standing open stops below the wall
    that goes on above and behind it (within ``_BEHIND`` of the floor-to-top height; a scan that
    stops below the ceiling stops above the wall too).
    """
    along = np.cross(m.u, n)
    pos = m.centroids @ along
    dist = m.centroids @ n + d
    strip = (pos > float(width.min())) & (pos < float(width.max()))
    strip &= (dist < _WALL_BAND * tol) & (dist > -_BEHIND * rise)
    local_top = float(np.percentile(m.face_h[strip], 99)) if strip.any() else float(corner_h.max())
    return float(np.percentile(corner_h, 99)) >= local_top - _TOP_GAP * rise
