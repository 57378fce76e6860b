"""Procedural rooms shaped like phone scans, and writers for every textured layout lasst reads.

:func:`make_scan_room` builds what a scanner app exports: every surface single-sided (floor,
walls and ceiling face into the room; furniture is open at the bottom, as a scan never sees an
underside), one texture atlas holding every surface's pattern, per-vertex UVs, NYU40 labels per
vertex (floor 2, wall 1, ceiling 22, bed 4, sofa 6, table 7, cabinet 3, lamp 35, picture 11,
wardrobe 39), z up, metres. Furniture keeps a gap from the walls, a picture hangs a few
centimetres in front of one wall, and each surface has its own vertices, so every label is
unambiguous.

The hard cases of real scans are options: ``warp`` bends the floor (a real floor varies by
7-8 cm in height), ``noise`` jitters every vertex (which tilts small triangles), ``doorway``
opens the east wall onto a corridor scanned beyond it (its floor and back wall), and
``wardrobe`` pushes a tall wardrobe flush against the north wall.

Writers put a room into a file in a chosen up-axis frame (``input = scene @ M`` where
``M = rotation_to_z_up(up)``):

- :func:`write_scan_glb`: a GLB with one mesh per part under its own node transform (furniture
  stored at its origin and moved there by the node), base colour texture;
- :func:`write_scan_obj`: OBJ + MTL + PNG (textured) or ``v x y z r g b`` (vertex colours);
- :func:`write_scan_ply`: PLY naming a ``TextureFile`` with ``texture_u/texture_v``, or with
  ``red/green/blue`` vertex colours.

Vertex order in every file is the room's, so ``room.labels`` are the ground truth of a loaded
file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lasst.gravity import rotation_to_z_up
from lasst.scene.textured import sample_texture

_TILE = 64
_ATLAS_TILES = 8


@dataclass(frozen=True, eq=False)
class ScanPart:
    """One surface group written as one mesh: ``start:stop`` vertex range, its centre offset."""

    name: str
    start: int
    stop: int
    label: int


@dataclass(frozen=True, eq=False)
class ScanRoom:
    """A scan-like room: z-up arrays plus the texture atlas (``image`` (H, W, 3) uint8 sRGB)."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    image: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    parts: tuple[ScanPart, ...]

    def in_frame(self, up: str) -> np.ndarray:
        """The vertices as a file with this up axis stores them."""
        return self.vertices @ rotation_to_z_up(up)


def _grid(origin, e1, e2, normal, step: float):
    """A subdivided rectangle ``origin + s e1 + t e2`` whose faces face ``normal``;
    returns ``(vertices, faces, local uv in [0,1]^2)``."""
    origin, e1, e2 = (np.asarray(a, dtype=np.float64) for a in (origin, e1, e2))
    n1 = max(1, int(np.ceil(np.linalg.norm(e1) / step - 1e-9)))
    n2 = max(1, int(np.ceil(np.linalg.norm(e2) / step - 1e-9)))
    s, t = np.meshgrid(np.linspace(0, 1, n1 + 1), np.linspace(0, 1, n2 + 1), indexing="ij")
    s, t = s.ravel(), t.ravel()
    v = origin + s[:, None] * e1 + t[:, None] * e2
    idx = np.arange((n1 + 1) * (n2 + 1)).reshape(n1 + 1, n2 + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    if np.dot(np.cross(e1, e2), normal) < 0:
        f = f[:, ::-1]
    return v, f, np.stack([s, t], 1)


def _open_box(lo, hi, step: float):
    """Top and four sides of a box, facing outwards, no bottom."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = hi - lo
    ex, ey, ez = np.array([dx, 0, 0]), np.array([0, dy, 0]), np.array([0, 0, dz])
    return [
        _grid((lo[0], lo[1], hi[2]), ex, ey, (0, 0, 1), step),
        _grid(lo, ex, ez, (0, -1, 0), step),
        _grid((lo[0], hi[1], lo[2]), ex, ez, (0, 1, 0), step),
        _grid(lo, ey, ez, (-1, 0, 0), step),
        _grid((hi[0], lo[1], lo[2]), ey, ez, (1, 0, 0), step),
    ]


def _atlas_tile(index: int, colour, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A 64-pixel tile: the surface colour with a checker, and its top-left pixel."""
    yy, xx = np.mgrid[0:_TILE, 0:_TILE]
    checker = (((xx // 8) + (yy // 8)) % 2)[:, :, None] * 0.12 - 0.06
    tile = np.clip(np.asarray(colour)[None, None, :] + checker
                   + rng.normal(0, 0.01, (_TILE, _TILE, 3)), 0, 1)
    row, col = divmod(index, _ATLAS_TILES)
    return (tile * 255).round().astype(np.uint8), np.array([row * _TILE, col * _TILE])


def _without(grid, lo, hi):
    """A grid less its faces whose centroids lie inside the box ``lo``-``hi`` (an opening)."""
    v, f, uv = grid
    c = v[f].mean(axis=1)
    f = f[~((c > np.asarray(lo)) & (c < np.asarray(hi))).all(axis=1)]
    used = np.unique(f)
    index = np.full(len(v), -1)
    index[used] = np.arange(len(used))
    return v[used], index[f], uv[used]


def make_scan_room(seed: int = 0, size: tuple[float, float, float] = (5.0, 4.0, 2.6),
                   step: float = 0.25, ceiling: bool = True, noise: float = 0.0,
                   warp: float = 0.0, doorway: bool = False, wardrobe: bool = False) -> ScanRoom:
    """A scan-like room (see the module docstring); ``step`` is the edge length in metres,
    ``noise`` the std (metres) of the scanner noise added to every vertex position, ``warp``
    the floor's height variation (metres, peak to peak)."""
    rng = np.random.default_rng(seed)
    w, d, h = (float(x) for x in size)
    if min(w, d, h) < 2.0:
        raise ValueError(f"size must be at least 2 m each way, got {size!r}")
    surfaces: list[tuple[str, int, tuple, list]] = [
        ("floor", 2, (0.55, 0.45, 0.35), [_grid((0, 0, 0), (w, 0, 0), (0, d, 0), (0, 0, 1), step)]),
        ("wall_south", 1, (0.85, 0.85, 0.8), [_grid((0, 0, 0), (w, 0, 0), (0, 0, h), (0, 1, 0), step)]),
        ("wall_north", 1, (0.8, 0.85, 0.85), [_grid((0, d, 0), (w, 0, 0), (0, 0, h), (0, -1, 0), step)]),
        ("wall_west", 1, (0.85, 0.8, 0.85), [_grid((0, 0, 0), (0, d, 0), (0, 0, h), (1, 0, 0), step)]),
        ("wall_east", 1, (0.8, 0.8, 0.8), [_grid((w, 0, 0), (0, d, 0), (0, 0, h), (-1, 0, 0), step)]),
    ]
    if doorway:
        # a 1 m opening in the east wall; beyond it 1.5 m of corridor floor and its far wall
        lo, hi = (w - 1, d / 2 - 0.5, -1), (w + 1, d / 2 + 0.5, 2.1)
        surfaces[4] = (*surfaces[4][:3], [_without(surfaces[4][3][0], lo, hi)])
        surfaces.append(("corridor_floor", 2, (0.55, 0.45, 0.35),
                         [_grid((w, d / 2 - 1.0, 0), (1.5, 0, 0), (0, 2.0, 0), (0, 0, 1), step)]))
        surfaces.append(("corridor_wall", 1, (0.8, 0.8, 0.8),
                         [_grid((w + 1.5, d / 2 - 1.0, 0), (0, 2.0, 0), (0, 0, h), (-1, 0, 0),
                                step)]))
    if ceiling:
        surfaces.append(("ceiling", 22, (0.95, 0.95, 0.95),
                         [_grid((0, 0, h), (w, 0, 0), (0, d, 0), (0, 0, -1), step)]))
    gap = 0.08
    jitter = rng.uniform(-0.15, 0.15, 4)
    furniture = [
        ("bed", 4, (0.3, 0.4, 0.7), (gap, gap + 0.2 + jitter[0], 0), (gap + 2.0, gap + 1.8 + jitter[0], 0.55)),
        ("sofa", 6, (0.6, 0.2, 0.2), (w - gap - 0.9, d / 2 - 1.0 + jitter[1], 0), (w - gap, d / 2 + 1.0 + jitter[1], 0.8)),
        ("table", 7, (0.5, 0.35, 0.2), (w / 2 - 0.6 + jitter[2], d / 2 - 0.4, 0), (w / 2 + 0.6 + jitter[2], d / 2 + 0.4, 0.75)),
        ("cabinet", 3, (0.4, 0.3, 0.25), (w / 2 - 0.5 + jitter[3], d - gap - 0.5, 0), (w / 2 + 0.5 + jitter[3], d - gap, 1.2)),
        ("lamp", 35, (0.9, 0.8, 0.3), (w - gap - 0.35, gap, 0), (w - gap, gap + 0.35, 1.5)),
    ]
    if wardrobe:
        # flush against the north wall (1 cm), taller than half the room: its front is a wall
        # in every way but one, the wall standing right behind it
        furniture.append(("wardrobe", 39, (0.45, 0.35, 0.3), (0.4, d - 0.61, 0), (1.6, d - 0.01, 2.0)))
    for name, label, colour, lo, hi in furniture:
        box = _open_box(lo, hi, step / 2)
        if name == "wardrobe":
            del box[2]   # its back, against the wall, is never scanned
        surfaces.append((name, label, colour, box))
    # a picture 4 cm in front of the south wall: a thin box, seen from the room
    surfaces.append(("picture", 11, (0.2, 0.6, 0.3),
                     [_grid((w / 2 - 0.5, 0.04, 1.2), (1.0, 0, 0), (0, 0, 0.7), (0, 1, 0), step / 2)]))

    image = np.zeros((_TILE * _ATLAS_TILES, _TILE * _ATLAS_TILES, 3), dtype=np.uint8)
    size_px = image.shape[0]
    verts, faces, uvs, labels, parts = [], [], [], [], []
    tile_index = 0
    offset = 0
    for name, label, colour, grids in surfaces:
        start = offset
        for v, f, local in grids:
            tile, (row, col) = _atlas_tile(tile_index, colour, rng)
            image[row:row + _TILE, col:col + _TILE] = tile
            margin = 2.0
            px = col + margin + local[:, 0] * (_TILE - 2 * margin)
            py = row + margin + local[:, 1] * (_TILE - 2 * margin)
            uvs.append(np.stack([px / size_px, 1.0 - py / size_px], 1))
            verts.append(v)
            faces.append(f + offset)
            labels.append(np.full(len(v), label, dtype=np.int64))
            offset += len(v)
            tile_index += 1
        parts.append(ScanPart(name, start, offset, label))
    uv = np.concatenate(uvs)
    vertices = np.concatenate(verts)
    labels_all = np.concatenate(labels)
    if warp > 0:
        ground = labels_all == 2
        x, y = vertices[ground, 0], vertices[ground, 1]
        vertices[ground, 2] += warp / 2 * np.sin(np.pi * x / w) * np.cos(np.pi * y / d)
    vertices = vertices + rng.normal(0.0, noise, vertices.shape) if noise > 0 else vertices
    vertices = vertices.astype(np.float32).astype(np.float64)
    return ScanRoom(vertices=vertices, faces=np.concatenate(faces).astype(np.int64), uv=uv,
                    image=image, colors=sample_texture(image, uv), labels=labels_all,
                    parts=tuple(parts))


def _texture_png(room: ScanRoom, path: Path) -> None:
    from PIL import Image

    Image.fromarray(room.image).save(path)


def write_scan_glb(room: ScanRoom, path: str | Path, up: str = "+y", textured: bool = True
                   ) -> Path:
    """A GLB with one mesh per part, each under a node that translates it into place."""
    import trimesh
    from PIL import Image

    path = Path(path)
    verts = room.in_frame(up)
    scene = trimesh.Scene()
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(room.image),
                                                   baseColorFactor=[255, 255, 255, 255])
    for part in room.parts:
        sl = slice(part.start, part.stop)
        v = verts[sl]
        origin = v.min(axis=0)
        faces = room.faces[(room.faces >= part.start).all(1) & (room.faces < part.stop).all(1)]
        if textured:
            visual = trimesh.visual.TextureVisuals(uv=room.uv[sl], material=material)
        else:
            from lasst.scene.textured import srgb_to_linear

            lin = srgb_to_linear(room.colors[sl])  # glTF vertex colours are linear
            visual = trimesh.visual.ColorVisuals(
                vertex_colors=np.concatenate([(lin * 255).round(), np.full((len(v), 1), 255)],
                                             1).astype(np.uint8))
        mesh = trimesh.Trimesh(v - origin, faces - part.start, visual=visual, process=False)
        transform = np.eye(4)
        transform[:3, 3] = origin
        scene.add_geometry(mesh, node_name=part.name, geom_name=part.name, transform=transform)
    path.write_bytes(scene.export(file_type="glb"))
    return path


def write_scan_obj(room: ScanRoom, path: str | Path, up: str = "+z", textured: bool = True
                   ) -> Path:
    """``room.obj`` (+ ``.mtl`` and ``.png`` beside it when textured)."""
    path = Path(path)
    v = room.in_frame(up)
    lines = []
    if textured:
        lines.append(f"mtllib {path.stem}.mtl")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v]
        lines += [f"vt {s:.9g} {t:.9g}" for s, t in room.uv]
        lines.append(f"usemtl {path.stem}")
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in room.faces + 1]
        path.with_suffix(".mtl").write_text(
            f"newmtl {path.stem}\nKd 1 1 1\nmap_Kd {path.stem}.png\n")
        _texture_png(room, path.with_suffix(".png"))
    else:
        lines += [f"v {x:.9g} {y:.9g} {z:.9g} {r:.6g} {g:.6g} {b:.6g}"
                  for (x, y, z), (r, g, b) in zip(v, room.colors)]
        lines += [f"f {a} {b} {c}" for a, b, c in room.faces + 1]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_scan_ply(room: ScanRoom, path: str | Path, up: str = "+z", textured: bool = True
                   ) -> Path:
    """A binary PLY with ``texture_u/texture_v`` and a ``TextureFile`` comment, or colours."""
    from plyfile import PlyData, PlyElement

    path = Path(path)
    v = room.in_frame(up).astype(np.float32)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if textured:
        fields += [("texture_u", "f4"), ("texture_v", "f4")]
    else:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    data = np.empty(len(v), dtype=fields)
    data["x"], data["y"], data["z"] = v.T
    comments = []
    if textured:
        data["texture_u"], data["texture_v"] = room.uv.T.astype(np.float32)
        comments = [f"TextureFile {path.stem}.png"]
        _texture_png(room, path.with_suffix(".png"))
    else:
        rgb = (room.colors * 255).round().astype(np.uint8)
        data["red"], data["green"], data["blue"] = rgb.T
    face = np.empty(len(room.faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = room.faces
    PlyData([PlyElement.describe(data, "vertex"), PlyElement.describe(face, "face")],
            comments=comments).write(str(path))
    return path
