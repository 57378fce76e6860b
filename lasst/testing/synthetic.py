"""Procedural test rooms and writers for every scene layout :func:`lasst.scene.load_scene` reads.

:func:`make_room` builds an open-top room (floor, walls, table, sofa, refrigerator, chairs, a bed
or a cabinet, a picture) out of subdivided closed boxes, z up, metres, with NYU40 labels per
vertex. Every box has its own vertices, so each vertex's label is unambiguous.
:func:`make_open_room` builds what real scans look like instead: floor and walls as single
sheets of triangles facing into the room (no thickness, no outside), open at the top.

The writers of every layout (:func:`write_scannet_pair`, :func:`write_scenenn`, ...) live in
:mod:`lasst.testing.synthetic_layouts` and are importable from here too, so a test writes
``from lasst.testing.synthetic import make_room, write_scannet_pair``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lasst.scene import Scene
from lasst.testing.synthetic_layouts import __all__ as _LAYOUT_NAMES
from lasst.testing.synthetic_layouts import (
    connected_components,
    label_palette,
    write_authors_layout,
    write_obj_with_labels,
    write_ply,
    write_scannet_pair,
    write_scenenn,
    write_single_ply,
)

__all__ = ["make_room", "make_open_room", *_LAYOUT_NAMES]

DEFAULT_TARGET_VERTICES = 6000


@dataclass(frozen=True)
class _Box:
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    label: int
    colour: tuple[float, float, float]


def _box_divisions(size: np.ndarray, h: float) -> np.ndarray:
    return np.maximum(1, np.ceil(size / h - 1e-9)).astype(np.int64)


def _box_counts(div: np.ndarray) -> tuple[int, int]:
    a, b, c = (int(x) for x in div)
    verts = (a + 1) * (b + 1) * (c + 1) - max(a - 1, 0) * max(b - 1, 0) * max(c - 1, 0)
    return verts, 4 * (a * b + b * c + c * a)


def _box_mesh(lo: np.ndarray, hi: np.ndarray, div: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented box surface on a lattice of ``div`` cells per axis.

    Returns ``(vertices (k,3) float64, faces (f,3) int64)``.
    """
    a, b, c = (int(x) for x in div)
    ii, jj, kk = np.meshgrid(np.arange(a + 1), np.arange(b + 1), np.arange(c + 1), indexing="ij")
    boundary = (ii == 0) | (ii == a) | (jj == 0) | (jj == b) | (kk == 0) | (kk == c)
    index = np.full(boundary.shape, -1, dtype=np.int64)
    index[boundary] = np.arange(int(boundary.sum()))
    frac = np.stack([ii[boundary] / a, jj[boundary] / b, kk[boundary] / c], axis=1)
    verts = lo + frac * (hi - lo)

    faces = []

    def grid(sl: np.ndarray, flip: bool) -> None:
        # sl: 2-D index grid (u, v); quads (u,v)-(u+1,v)-(u+1,v+1)-(u,v+1)
        p00, p10 = sl[:-1, :-1].ravel(), sl[1:, :-1].ravel()
        p11, p01 = sl[1:, 1:].ravel(), sl[:-1, 1:].ravel()
        if flip:
            t1 = np.stack([p00, p01, p11], axis=1)
            t2 = np.stack([p00, p11, p10], axis=1)
        else:
            t1 = np.stack([p00, p10, p11], axis=1)
            t2 = np.stack([p00, p11, p01], axis=1)
        faces.append(np.concatenate([t1, t2], axis=0))

    # For a side with outward normal +axis, grid axes (u, v) with u x v = +axis keeps the
    # winding counter-clockwise seen from outside.
    grid(index[a, :, :], flip=False)  # +x: (y, z)
    grid(index[0, :, :], flip=True)  # -x
    grid(index[:, b, :].T, flip=False)  # +y: (z, x)
    grid(index[:, 0, :].T, flip=True)  # -y
    grid(index[:, :, c], flip=False)  # +z: (x, y)
    grid(index[:, :, 0], flip=True)  # -z
    return verts, np.concatenate(faces, axis=0)


def _layout(rng: np.random.Generator, size, second: str | None, with_picture: bool) -> list[_Box]:
    W, D, H = size
    t = 0.1  # wall thickness
    boxes: list[_Box] = []

    def add(lo, hi, label, colour):
        boxes.append(_Box(tuple(map(float, lo)), tuple(map(float, hi)), int(label), tuple(colour)))

    def jitter(c, amount=0.04):
        return tuple(np.clip(np.asarray(c) + rng.uniform(-amount, amount, 3), 0.02, 0.98))

    floor_c = jitter((0.55, 0.40, 0.26))
    wall_c = jitter((0.86, 0.84, 0.78), 0.02)
    add((0, 0, -0.05), (W, D, 0.0), 2, floor_c)
    add((-t, -t, -0.05), (W + t, 0, H), 1, wall_c)  # south
    add((-t, D, -0.05), (W + t, D + t, H), 1, wall_c)  # north
    add((-t, 0, -0.05), (0, D, H), 1, wall_c)  # west
    add((W, 0, -0.05), (W + t, D, H), 1, wall_c)  # east

    # table in the middle, with legs
    tw, td, th = rng.uniform(1.1, 1.5), rng.uniform(0.7, 0.9), 0.75
    cx, cy = W * rng.uniform(0.45, 0.55), D * rng.uniform(0.45, 0.55)
    table_c = jitter((0.42, 0.27, 0.15))
    add((cx - tw / 2, cy - td / 2, th - 0.05), (cx + tw / 2, cy + td / 2, th), 7, table_c)
    for sx in (-1, 1):
        for sy in (-1, 1):
            lx, ly = cx + sx * (tw / 2 - 0.08), cy + sy * (td / 2 - 0.08)
            add((lx - 0.03, ly - 0.03, 0.0), (lx + 0.03, ly + 0.03, th - 0.05), 7, table_c)

    # two chairs facing the table
    chair_c = jitter((0.62, 0.22, 0.16))
    for side in (-1, 1):
        sx = cx
        sy = cy + side * (td / 2 + 0.35)
        add((sx - 0.22, sy - 0.22, 0.42), (sx + 0.22, sy + 0.22, 0.47), 5, chair_c)
        back_y = sy + side * 0.19
        add((sx - 0.22, back_y - 0.03, 0.47), (sx + 0.22, back_y + 0.03, 0.95), 5, chair_c)
        for lx in (-1, 1):
            for ly in (-1, 1):
                px, py = sx + lx * 0.18, sy + ly * 0.18
                add((px - 0.02, py - 0.02, 0.0), (px + 0.02, py + 0.02, 0.42), 5, chair_c)

    # sofa along the north wall
    sofa_c = jitter((0.30, 0.38, 0.55))
    sw = rng.uniform(1.8, 2.2)
    s0 = W * 0.5 - sw / 2
    add((s0, D - 0.9, 0.0), (s0 + sw, D - 0.05, 0.45), 6, sofa_c)
    add((s0, D - 0.25, 0.45), (s0 + sw, D - 0.05, 0.85), 6, sofa_c)
    add((s0 - 0.15, D - 0.9, 0.0), (s0, D - 0.05, 0.62), 6, sofa_c)
    add((s0 + sw, D - 0.9, 0.0), (s0 + sw + 0.15, D - 0.05, 0.62), 6, sofa_c)

    # refrigerator in the south-east corner
    fridge_c = jitter((0.90, 0.91, 0.93), 0.02)
    add((W - 0.8, 0.05, 0.0), (W - 0.1, 0.75, 1.8), 24, fridge_c)

    # bed or cabinet in the south-west corner
    if second is None:
        second = "bed" if rng.random() < 0.5 else "cabinet"
    if second == "bed":
        frame_c = jitter((0.50, 0.35, 0.22))
        add((0.05, 0.05, 0.0), (1.65, 2.1, 0.3), 4, frame_c)
        add((0.1, 0.1, 0.3), (1.6, 2.05, 0.5), 4, jitter((0.92, 0.92, 0.88), 0.02))
        add((0.05, 0.05, 0.3), (1.65, 0.12, 0.95), 4, frame_c)
    elif second == "cabinet":
        add((0.05, 0.05, 0.0), (1.25, 0.6, 0.9), 3, jitter((0.70, 0.62, 0.48)))
    else:
        raise ValueError(f"second must be 'bed', 'cabinet' or None, got {second!r}")

    if with_picture:
        pw, ph = rng.uniform(0.6, 1.0), rng.uniform(0.4, 0.7)
        px = W * rng.uniform(0.35, 0.65)
        add((px - pw / 2, 0.0, 1.3), (px + pw / 2, 0.03, 1.3 + ph), 11, jitter((0.25, 0.55, 0.35), 0.1))
    return boxes


def _sheet(origin, u, v, nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """A flat grid of nu x nv quads spanning origin + [0,1]u + [0,1]v, single-sided: every
    triangle is counter-clockwise seen from the side u x v points to."""
    i, j = np.meshgrid(np.arange(nu + 1), np.arange(nv + 1), indexing="ij")
    verts = (np.asarray(origin, float) + (i / nu).reshape(-1, 1) * np.asarray(u, float)
             + (j / nv).reshape(-1, 1) * np.asarray(v, float))
    index = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    p00, p10 = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    p11, p01 = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])
    return verts, faces


def make_open_room(seed: int = 0, resolution: float | None = None,
                   target_vertices: int | None = None,
                   size: tuple[float, float, float] = (5.0, 4.0, 2.6),
                   noise: float = 0.02) -> Scene:
    """A single-sided, open room like a real scan: the floor (NYU40 2) and four walls (1) are
    sheets one triangle thick whose normals face into the room, with no ceiling; a table (7)
    and a refrigerator (24) stand in it as closed, outward-facing boxes. Seen from cameras on
    the unit sphere of the normalised room (most of them outside the walls), the walls show
    their backs unless back faces are culled.

    resolution: grid edge length in metres (default 0.1, about 7000 vertices);
    target_vertices overrides it with the edge that gives about that many (e.g. 150000 for a
    ScanNet-sized mesh).
    """
    W, D, H = (float(x) for x in size)
    if min(W, D, H) <= 1.0:
        raise ValueError(f"size must be (width, depth, height) each above 1 m, got {size!r}")
    rng = np.random.default_rng(seed)
    boxes = [((W - 0.8, 0.05, 0.0), (W - 0.1, 0.75, 1.8), 24, (0.90, 0.91, 0.93)),
             ((W / 2 - 0.6, D / 2 - 0.4, 0.0), (W / 2 + 0.6, D / 2 + 0.4, 0.75), 7,
              (0.42, 0.27, 0.15))]
    if target_vertices is not None:
        area = W * D + 2 * (W + D) * H + sum(
            2 * ((hi[0] - lo[0]) * (hi[1] - lo[1]) + (hi[1] - lo[1]) * (hi[2] - lo[2])
                 + (hi[0] - lo[0]) * (hi[2] - lo[2])) for lo, hi, _, _ in boxes)
        if target_vertices < 100:
            raise ValueError(f"target_vertices must be at least 100, got {target_vertices!r}")
        resolution = math.sqrt(area / target_vertices)
    h = 0.1 if resolution is None else float(resolution)
    if not h > 0:
        raise ValueError(f"resolution must be a positive edge length in metres, got {h!r}")

    def n(length: float) -> int:
        return max(1, int(math.ceil(length / h - 1e-9)))

    # (origin, u, v) with u x v pointing into the room
    sheets = [((0, 0, 0), (W, 0, 0), (0, D, 0), 2, (0.55, 0.40, 0.26)),      # floor, up
              ((0, 0, 0), (0, 0, H), (W, 0, 0), 1, (0.86, 0.84, 0.78)),      # south, +y
              ((0, D, 0), (W, 0, 0), (0, 0, H), 1, (0.80, 0.84, 0.86)),      # north, -y
              ((0, 0, 0), (0, D, 0), (0, 0, H), 1, (0.84, 0.80, 0.76)),      # west, +x
              ((W, 0, 0), (0, 0, H), (0, D, 0), 1, (0.78, 0.86, 0.80))]      # east, -x
    verts, faces, cols, labs = [], [], [], []
    offset = 0

    def add(v, f, label, colour):
        nonlocal offset
        verts.append(v)
        faces.append(f + offset)
        cols.append(np.asarray(colour) + rng.normal(0.0, noise, size=(len(v), 3)))
        labs.append(np.full(len(v), label, dtype=np.int64))
        offset += len(v)

    for origin, u, v, label, colour in sheets:
        add(*_sheet(origin, u, v, n(np.linalg.norm(u)), n(np.linalg.norm(v))), label, colour)
    for lo, hi, label, colour in boxes:
        ext = np.subtract(hi, lo)
        add(*_box_mesh(np.asarray(lo, float), np.asarray(hi, float), _box_divisions(ext, h)),
            label, colour)
    vertices = np.concatenate(verts).astype(np.float32).astype(np.float64)
    return Scene(vertices=vertices, faces=np.concatenate(faces),
                 colors=_quantise_colours(np.concatenate(cols)), labels=np.concatenate(labs),
                 has_colors=True,
                 source=f"synthetic single-sided open room (seed={seed}, {len(vertices)} "
                        f"vertices)", warnings=())


def _quantise_colours(c: np.ndarray) -> np.ndarray:
    """float32 colours that are exactly k/255 (so 8-bit file layouts round-trip bit-exactly)."""
    return (np.round(np.clip(c, 0, 1) * 255.0) / 255.0).astype(np.float32)


def make_room(
    seed: int = 0,
    target_vertices: int | None = None,
    resolution: float | None = None,
    size: tuple[float, float, float] | None = None,
    second: str | None = None,
    with_picture: bool = True,
    noise: float = 0.02,
) -> Scene:
    """A procedurally generated, labelled, coloured room as a :class:`~lasst.scene.Scene`.

    Args:
        seed: RNG seed; the same arguments always give the same room.
        target_vertices: approximate vertex count (default 6000; ``90000`` gives a
            ScanNet-sized mesh with about 180k faces). Ignored when ``resolution`` is given.
        resolution: box subdivision edge length in metres (overrides ``target_vertices``).
        size: room ``(width, depth, height)`` in metres; default drawn around 5 x 4 x 2.6.
        second: ``"bed"``, ``"cabinet"`` or None (chosen by the seed).
        with_picture: hang a picture (NYU40 11) on the south wall.
        noise: std of per-vertex colour noise.

    Returns:
        Scene with ``vertices (n,3) float64`` (float32-representable, z up, open top),
        ``faces (m,3) int64``, ``colors (n,3) float32`` (exact multiples of 1/255),
        ``labels (n,) int64`` among {1 wall, 2 floor, 3 cabinet or 4 bed, 5 chair, 6 sofa,
        7 table, 11 picture, 24 refrigerator}.
    """
    rng = np.random.default_rng(seed)
    if size is None:
        size = (float(rng.uniform(4.5, 5.5)), float(rng.uniform(3.6, 4.4)), 2.6)
    if len(size) != 3 or min(size) <= 1.0:
        raise ValueError(f"size must be (width, depth, height) each above 1 m, got {size!r}")
    boxes = _layout(rng, tuple(float(s) for s in size), second, with_picture)
    extents = [np.subtract(b.hi, b.lo) for b in boxes]

    def count(h: float) -> int:
        return sum(_box_counts(_box_divisions(e, h))[0] for e in extents)

    if resolution is not None:
        if not resolution > 0:
            raise ValueError(f"resolution must be a positive edge length in metres, got {resolution!r}")
        h = float(resolution)
    else:
        target = DEFAULT_TARGET_VERTICES if target_vertices is None else int(target_vertices)
        minimum = count(1e9)
        if target < minimum:
            raise ValueError(f"target_vertices must be at least {minimum}, got {target_vertices!r}")
        lo_h, hi_h = 1e-3, 10.0  # count(lo_h) >= target >= count(hi_h)
        for _ in range(60):
            mid = math.sqrt(lo_h * hi_h)
            if count(mid) >= target:
                lo_h = mid
            else:
                hi_h = mid
        h = lo_h if abs(count(lo_h) - target) <= abs(count(hi_h) - target) else hi_h

    verts, faces, cols, labs = [], [], [], []
    offset = 0
    for box, ext in zip(boxes, extents):
        v, f = _box_mesh(np.asarray(box.lo), np.asarray(box.hi), _box_divisions(ext, h))
        verts.append(v)
        faces.append(f + offset)
        c = np.asarray(box.colour) + rng.normal(0.0, noise, size=(len(v), 3))
        cols.append(c)
        labs.append(np.full(len(v), box.label, dtype=np.int64))
        offset += len(v)
    vertices = np.concatenate(verts).astype(np.float32).astype(np.float64)
    return Scene(
        vertices=vertices,
        faces=np.concatenate(faces),
        colors=_quantise_colours(np.concatenate(cols)),
        labels=np.concatenate(labs),
        has_colors=True,
        source=f"synthetic room (seed={seed}, {len(vertices)} vertices)",
        warnings=(),
    )
