"""Writers of a stylised scene, each all-or-nothing (temporary file, then rename)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lasst.atomic import atomic_open


def _float_format(values: np.ndarray) -> str:
    """Shortest printf format that round-trips ``values`` exactly (float32-exact -> %.9g)."""
    if np.array_equal(values.astype(np.float32).astype(np.float64), values):
        return "%.9g"
    return "%.17g"


def write_obj(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
) -> Path:
    """Write ``v x y z r g b`` lines and ``f a b c`` (1-based) faces, atomically.

    Args:
        path: destination ``.obj``; written to a temp file in the same directory, then renamed.
        vertices: ``(n, 3)`` float coordinates.
        faces: ``(m, 3)`` int 0-based indices.
        colors: ``(n, 3)`` float in [0, 1].

    Values are printed so they read back exactly (float32 values and colours with ``%.9g``).
    Returns the destination path. Raises ``ValueError`` on bad shapes.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    c = np.asarray(colors, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (n, 3), got {v.shape}")
    n = v.shape[0]
    if c.shape != (n, 3):
        raise ValueError(f"colors must have shape ({n}, 3), got {c.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (m, 3), got {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= n):
        raise ValueError(f"face indices must lie in 0..{n - 1}, got range {f.min()}..{f.max()}")
    if not np.isfinite(v).all() or not np.isfinite(c).all():
        raise ValueError("vertices and colors must be finite, got NaN or infinite values")
    # colours as float32 (what Scene stores), so they read back bit-exactly
    c = c.astype(np.float32).astype(np.float64)
    vf, cf = _float_format(v), "%.9g"
    exact32 = " (float32 coordinates)" if vf == "%.9g" else ""
    header = f"# lasst OBJ: {n} vertices (v x y z r g b){exact32}, {f.shape[0]} faces\n"
    vtext = ((f"v {vf} {vf} {vf} {cf} {cf} {cf}\n") * n) % tuple(
        np.concatenate([v, c], axis=1).ravel().tolist()
    )
    ftext = ("f %d %d %d\n" * f.shape[0]) % tuple((f.astype(np.int64) + 1).ravel().tolist())
    dest = Path(path)
    with atomic_open(dest, "w", encoding="ascii", newline="\n") as fh:
        fh.write(header)
        fh.write(vtext)
        fh.write(ftext)
    return dest


# --------------------------------------------------------------------------------------------
# engine-ready formats

RESULT_FORMATS = {"obj": "scene.obj", "glb": "scene.glb", "ply": "scene.ply"}
BAKED_FILE = "scene_textured.glb"


def check_formats(formats: str | list[str] | tuple[str, ...]) -> list[str]:
    """``"glb,ply"`` or a list -> the list of format names; ``ValueError`` for an unknown one."""
    items = formats.split(",") if isinstance(formats, str) else list(formats)
    out = []
    for item in (str(i).strip().lower().lstrip(".") for i in items):
        if not item:
            continue
        if item not in RESULT_FORMATS:
            raise ValueError(f"unknown output format {item!r}; choose from "
                             f"{', '.join(RESULT_FORMATS)}")
        if item not in out:
            out.append(item)
    return out


def _checked(scene, colors: np.ndarray) -> np.ndarray:
    c = np.asarray(colors, dtype=np.float64)
    if c.shape != (scene.n_vertices, 3):
        raise ValueError(f"colors must have shape ({scene.n_vertices}, 3), got {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError("colors must be finite, got NaN or infinite values")
    return np.clip(c, 0.0, 1.0)


def _rgba8(c: np.ndarray) -> np.ndarray:
    return np.concatenate([np.round(c * 255.0), np.full((len(c), 1), 255.0)], axis=1
                          ).astype(np.uint8)


def write_glb(path: str | os.PathLike, scene, colors: np.ndarray) -> Path:
    """One mesh with vertex colours as GLB, in the input's frame and units, atomically.

    Vertices and faces are the scene's, in its order, turned back into the file's frame
    (``scene.input_vertices()``), so a y-up GLB comes back y-up with the same vertex count.
    ``COLOR_0`` holds linear-light values, as the glTF specification defines it (lasst's
    colours are sRGB-encoded and are decoded on writing), 8 bits per channel.
    """
    import trimesh

    from lasst.scene.textured import srgb_to_linear

    c = _checked(scene, colors)
    mesh = trimesh.Trimesh(scene.input_vertices(), scene.faces,
                           vertex_colors=_rgba8(srgb_to_linear(c)), process=False)
    data = mesh.export(file_type="glb")
    dest = Path(path)
    with atomic_open(dest, "wb") as fh:
        fh.write(data)
    return dest


def write_ply(path: str | os.PathLike, scene, colors: np.ndarray) -> Path:
    """Binary PLY with ``red green blue`` (uchar, sRGB) vertex colours, the input's frame."""
    from plyfile import PlyData, PlyElement

    c = _checked(scene, colors)
    v = scene.input_vertices()
    exact32 = np.array_equal(v.astype(np.float32).astype(np.float64), v)
    vtype = "f4" if exact32 else "f8"
    data = np.empty(len(v), dtype=[("x", vtype), ("y", vtype), ("z", vtype),
                                   ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    data["x"], data["y"], data["z"] = v.T
    rgb = np.round(c * 255.0).astype(np.uint8)
    data["red"], data["green"], data["blue"] = rgb.T
    face = np.empty(scene.n_faces, dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = scene.faces
    ply = PlyData([PlyElement.describe(data, "vertex"), PlyElement.describe(face, "face")])
    dest = Path(path)
    with atomic_open(dest, "wb") as fh:
        ply.write(fh)
    return dest


def bake_colors(uv: np.ndarray, faces: np.ndarray, colors: np.ndarray, size: tuple[int, int],
                padding: int = 4) -> np.ndarray:
    """Rasterise per-vertex sRGB colours into a ``(H, W, 3) uint8`` texture over ``uv``.

    Each texel centre takes the barycentric blend (in linear light, encoded back to sRGB) of its
    triangle's vertex colours; the triangle is found by casting a ray at the texel through the
    mesh laid flat in UV space (lasst's ray caster, both sides drawn). Empty texels next to a
    chart take the colour of a filled neighbour, ``padding`` rings deep, so bilinear filtering
    at seams does not bleed in the background.
    """
    from lasst.render import INVALID_ID, RenderContext
    from lasst.scene.textured import linear_to_srgb, srgb_to_linear

    h, w = size
    flat = np.concatenate([uv, np.zeros((len(uv), 1))], axis=1).astype(np.float32)
    cast = RenderContext(flat, faces, cull_back_faces=False)
    ys, xs = np.mgrid[0:h, 0:w]
    u = (xs + 0.5) / w
    v = 1.0 - (ys + 0.5) / h
    rays = np.zeros((h, w, 6), dtype=np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2] = u, v, 1.0
    rays[..., 5] = -1.0
    prim, bary_uv = cast.cast_rays(rays.reshape(-1, 6))
    prim, bary_uv = prim.reshape(h, w), bary_uv.reshape(h, w, 2)
    hit = prim != INVALID_ID
    lin = srgb_to_linear(colors)
    out = np.zeros((h, w, 3))
    tri = faces[prim[hit].astype(np.int64)]
    b1, b2 = bary_uv[hit][:, :1], bary_uv[hit][:, 1:2]
    out[hit] = (1 - b1 - b2) * lin[tri[:, 0]] + b1 * lin[tri[:, 1]] + b2 * lin[tri[:, 2]]
    filled = hit.copy()
    for _ in range(padding):
        grown = out.copy()
        got = filled.copy()
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            src_f = np.roll(filled, (dy, dx), axis=(0, 1))
            take = ~got & src_f
            grown[take] = np.roll(out, (dy, dx), axis=(0, 1))[take]
            got |= take
        out, filled = grown, got
    return np.round(linear_to_srgb(out) * 255.0).astype(np.uint8)


def write_baked_glb(path: str | os.PathLike, scene, colors: np.ndarray,
                    size: int | None = None) -> Path:
    """The colours baked into a base-colour texture, as GLB in the input's frame, atomically.

    A textured input keeps its own UVs (and its texture's size); any other gets a new atlas
    from xatlas, whose charts split vertices at their seams, so that file can hold more
    vertices than the input.
    """
    import trimesh
    from PIL import Image

    c = _checked(scene, colors)
    vertices, faces = scene.input_vertices(), scene.faces
    if scene.texture is not None:
        uv = scene.texture.uv
        h, w = scene.texture.image.shape[:2] if size is None else (size, size)
    else:
        import xatlas

        vmap, faces, uv = xatlas.parametrize(vertices.astype(np.float32),
                                             scene.faces.astype(np.uint32))
        vmap = vmap.astype(np.int64)
        faces = faces.astype(np.int64)
        uv = uv.astype(np.float64)
        vertices, c = vertices[vmap], c[vmap]
        h = w = size or 1024
    image = bake_colors(uv, faces, c, (h, w))
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(image),
                                                   baseColorFactor=[255, 255, 255, 255])
    mesh = trimesh.Trimesh(vertices, faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))
    data = mesh.export(file_type="glb")
    dest = Path(path)
    with atomic_open(dest, "wb") as fh:
        fh.write(data)
    return dest


def write_result_files(directory: str | os.PathLike, scene, colors: np.ndarray,
                       formats: str | list[str] | tuple[str, ...] = ("glb", "ply"),
                       bake_texture: bool = False) -> list[Path]:
    """Write a stylised result's extra files into ``directory``; returns their paths.

    ``formats`` picks among :data:`RESULT_FORMATS` (``scene.obj``, ``scene.glb``,
    ``scene.ply``); ``bake_texture`` adds :data:`BAKED_FILE`. Every file is written to a
    temporary name and renamed, so none is ever half-written.
    """
    names = check_formats(formats)
    c = _checked(scene, colors)
    directory = Path(directory)
    written = []
    for name in names:
        dest = directory / RESULT_FORMATS[name]
        if name == "obj":
            written.append(write_obj(dest, scene.input_vertices(), scene.faces, c))
        elif name == "glb":
            written.append(write_glb(dest, scene, c))
        else:
            written.append(write_ply(dest, scene, c))
    if bake_texture:
        written.append(write_baked_glb(directory / BAKED_FILE, scene, c))
    return written
