"""Styled textures of a textured scan, on the file's own UVs and at its texture's resolution.

Residual transfer. The optimisation changes vertex colours; a texture holds detail those vertices
cannot. The styled texture is the input texture plus the colour change: at each texel whose
centre lies on a changed face, the face's three vertex colours before and after are blended
with the texel's barycentric weights in linear light; the change between the two blends is
added to the texel, clamped to [0, 1]. It is added in the sRGB encoding by default (the texel
keeps its encoded difference from its surroundings, so the pattern looks as strong on a
lighter or darker floor), or with ``encoding="linear"`` to the texel's linear value (its
contrast in reflectance: it fades as the floor lightens and grows as it darkens). A changed face is one with a vertex whose colour changed (so a face of
an unprompted category never is). The empty gutter texels next to a changed chart (on no face
at all) take the change of their neighbour, two rings deep, so a renderer's bilinear filter
does not pull the old colour in at the chart's edge; every other texel is the input's, byte for
byte.

Texels are found by rasterising the faces in UV space (:func:`uv_texel_hits`): a texel belongs to
a face when its centre ``((col + 0.5) / W, 1 - (row + 0.5) / H)`` lies inside the face's UV
triangle (edges included). Faces are walked in bands of texel rows so memory grows with the
styled texels, not with the atlas (a float copy of an 8192² atlas would be 800 MB).

The writers put the styled texture on the input's UVs: GLB (base-colour texture, PNG) and
OBJ + MTL + PNG, each file written atomically.
"""

from __future__ import annotations

import io
import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lasst.atomic import atomic_open
from lasst.output_files import TEXTURED_FILES

#: Texel candidates tested per band (about 100 bytes each while tested).
_BAND_TEXELS = 1 << 21
_INSIDE_EPS = 1e-9
#: Where a texel's detail rides on the change: "srgb" (the default) keeps its encoded
#: difference from the local base colour, so its contrast as seen is the input's whatever the
#: new base; "linear" adds the change to its linear-light value (its contrast in reflectance).
DETAIL_ENCODINGS = ("srgb", "linear")
#: Empty texels around a styled chart that take its change (see :func:`_pad_gutter`).
GUTTER_RINGS = 2


@dataclass(frozen=True)
class TexelHits:
    """Texels covered by faces: ``rows``/``cols`` (k,) int64, ``face`` (k,) int64 (an index into
    the faces given), ``bary`` (k, 3) float64 weights of the face's three corners."""

    rows: np.ndarray
    cols: np.ndarray
    face: np.ndarray
    bary: np.ndarray

    def __len__(self) -> int:
        return int(len(self.rows))


def _srgb_table() -> np.ndarray:
    from lasst.scene.textured import srgb_to_linear

    return srgb_to_linear(np.arange(256, dtype=np.float64) / 255.0)


def uv_texel_hits(uv: np.ndarray, faces: np.ndarray, size: tuple[int, int],
                  which: np.ndarray | None = None) -> TexelHits:
    """The texels of an ``size = (H, W)`` image whose centres lie in the UV triangles of
    ``faces[which]`` (all faces when None). A face whose UVs leave [0, 1] is moved by whole
    tiles to the tile of its centroid (glTF's REPEAT wrap); a texel on two faces appears
    twice (overlapping charts, shared edges)."""
    h, w = int(size[0]), int(size[1])
    if h < 1 or w < 1:
        raise ValueError(f"a texture size must be positive, got {size}")
    idx = np.arange(len(faces)) if which is None else np.flatnonzero(which) \
        if np.asarray(which).dtype == bool else np.asarray(which, dtype=np.int64)
    tri = np.asarray(uv, dtype=np.float64)[np.asarray(faces)[idx]]          # (F, 3, 2)
    tri = tri - np.floor(tri.mean(axis=1, keepdims=True))
    px = tri[..., 0] * w - 0.5
    py = (1.0 - tri[..., 1]) * h - 0.5
    c0 = np.clip(np.ceil(px.min(axis=1) - _INSIDE_EPS), 0, w).astype(np.int64)
    c1 = np.clip(np.floor(px.max(axis=1) + _INSIDE_EPS), -1, w - 1).astype(np.int64)
    r0 = np.clip(np.ceil(py.min(axis=1) - _INSIDE_EPS), 0, h).astype(np.int64)
    r1 = np.clip(np.floor(py.max(axis=1) + _INSIDE_EPS), -1, h - 1).astype(np.int64)
    widths = np.maximum(c1 - c0 + 1, 0)
    heights = np.maximum(r1 - r0 + 1, 0)
    area = (px[:, 1] - px[:, 0]) * (py[:, 2] - py[:, 0]) - (px[:, 2] - px[:, 0]) * (
        py[:, 1] - py[:, 0])
    keep = (widths > 0) & (heights > 0) & (np.abs(area) > 1e-12)
    # one span per (face, texel row): a band of spans is tested at a time
    span_face = np.repeat(np.flatnonzero(keep), heights[keep])
    first = np.cumsum(heights[keep]) - heights[keep]
    span_row = (np.arange(len(span_face)) - np.repeat(first, heights[keep])
                + np.repeat(r0[keep], heights[keep]))
    span_len = widths[span_face]
    ends = np.cumsum(span_len)
    out_r, out_c, out_f, out_b = [], [], [], []
    start = 0
    while start < len(span_face):
        stop = int(np.searchsorted(ends, (ends[start - 1] if start else 0) + _BAND_TEXELS,
                                   side="right"))
        stop = max(stop, start + 1)
        sf, sr, sl = span_face[start:stop], span_row[start:stop], span_len[start:stop]
        f = np.repeat(sf, sl)
        offs = np.arange(len(f)) - np.repeat(np.cumsum(sl) - sl, sl)
        cols = c0[f] + offs
        rows = np.repeat(sr, sl)
        x0, y0 = px[f, 0], py[f, 0]
        ex1, ey1 = px[f, 1] - x0, py[f, 1] - y0
        ex2, ey2 = px[f, 2] - x0, py[f, 2] - y0
        qx, qy = cols - x0, rows - y0
        d = area[f]
        b1 = (qx * ey2 - qy * ex2) / d
        b2 = (ex1 * qy - ey1 * qx) / d
        b0 = 1.0 - b1 - b2
        inside = (b0 >= -_INSIDE_EPS) & (b1 >= -_INSIDE_EPS) & (b2 >= -_INSIDE_EPS)
        out_r.append(rows[inside])
        out_c.append(cols[inside])
        out_f.append(idx[f[inside]])
        out_b.append(np.stack([b0[inside], b1[inside], b2[inside]], axis=1))
        start = stop
    if not out_r:
        z = np.zeros(0, dtype=np.int64)
        return TexelHits(z, z, z, np.zeros((0, 3)))
    return TexelHits(np.concatenate(out_r), np.concatenate(out_c), np.concatenate(out_f),
                     np.clip(np.concatenate(out_b), 0.0, 1.0))


def add_change(image: np.ndarray, hits: TexelHits, change: np.ndarray,
               encoding: str = "srgb") -> np.ndarray:
    """A copy of ``image`` (uint8 sRGB) with ``change`` (k, 3) added at the hit texels, in the
    sRGB encoding (``encoding="srgb"``, values in [0, 1]) or in linear light (``"linear"``),
    clamped to [0, 1]; a texel whose change is zero keeps its bytes."""
    from lasst.scene.textured import linear_to_srgb

    if encoding not in DETAIL_ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(DETAIL_ENCODINGS)}, got "
                         f"{encoding!r}")
    out = np.array(image[:, :, :3], dtype=np.uint8, copy=True)
    moved = np.any(change != 0.0, axis=1)
    rows, cols, change = hits.rows[moved], hits.cols[moved], change[moved]
    if encoding == "linear":
        value = linear_to_srgb(_srgb_table()[out[rows, cols]] + change)
    else:
        value = np.clip(out[rows, cols] / 255.0 + change, 0.0, 1.0)
    out[rows, cols] = np.round(value * 255.0).astype(np.uint8)
    return out


def texel_uv(rows: np.ndarray, cols: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(k, 2) UVs of texel centres (origin at the bottom-left)."""
    h, w = size
    return np.stack([(cols + 0.5) / w, 1.0 - (rows + 0.5) / h], axis=1)


def bilinear(values: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``values`` (h, w, C) float, bilinearly at each UV (texel centres at ``(i + 0.5) / w``,
    clamped at the border)."""
    h, w = values.shape[:2]
    x = np.clip(np.mod(uv[:, 0], 1.0) * w - 0.5, 0, w - 1)
    y = np.clip((1.0 - np.mod(uv[:, 1], 1.0)) * h - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return ((1 - fx) * (1 - fy) * values[y0, x0] + fx * (1 - fy) * values[y0, x1]
            + (1 - fx) * fy * values[y1, x0] + fx * fy * values[y1, x1])


def fill_rings(values: np.ndarray, known: np.ndarray, rings: int) -> np.ndarray:
    """``values`` (h, w, C) with texels outside ``known`` taking a known neighbour's value,
    ``rings`` deep (so a bilinear read at a chart's edge sees the chart's values)."""
    out, got = values.copy(), known.copy()
    h, w = known.shape
    for _ in range(rings):
        grown, now = out.copy(), got.copy()
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            src = np.zeros_like(got)
            moved = np.zeros_like(out)
            ys = slice(max(dy, 0), h + min(dy, 0))
            yd = slice(max(-dy, 0), h + min(-dy, 0))
            xs = slice(max(dx, 0), w + min(dx, 0))
            xd = slice(max(-dx, 0), w + min(-dx, 0))
            src[yd, xd], moved[yd, xd] = got[ys, xs], out[ys, xs]
            take = ~now & src
            grown[take] = moved[take]
            now |= take
        out, got = grown, now
    return out


def changed_faces(faces: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(m,) bool: faces with a vertex whose colour differs between ``before`` and ``after``."""
    moved = np.any(np.asarray(before) != np.asarray(after), axis=1)
    return moved[np.asarray(faces)].any(axis=1)


def residual_texture(uv: np.ndarray, faces: np.ndarray, image: np.ndarray, before: np.ndarray,
                     after: np.ndarray, encoding: str = "srgb") -> np.ndarray:
    """The input ``image`` plus the vertices' colour change (``before`` -> ``after``, sRGB per
    vertex), interpolated to each texel of a changed face in linear light and added in
    ``encoding`` (see the module docstring)."""
    from lasst.scene.textured import linear_to_srgb, srgb_to_linear

    faces = np.asarray(faces, dtype=np.int64)
    lin_before = srgb_to_linear(np.clip(np.asarray(before, np.float64), 0, 1))
    lin_after = srgb_to_linear(np.clip(np.asarray(after, np.float64), 0, 1))
    moved = changed_faces(faces, before, after)
    hits = uv_texel_hits(uv, faces, image.shape[:2], moved)
    tri = faces[hits.face]
    # the vertices' colours, before and after, blended at each texel in linear light
    at_before = np.einsum("kj,kjc->kc", hits.bary, lin_before[tri])
    at_after = np.einsum("kj,kjc->kc", hits.bary, lin_after[tri])
    change = (at_after - at_before if encoding == "linear"
              else linear_to_srgb(at_after) - linear_to_srgb(at_before))
    hits, change = _pad_gutter(uv, faces, image.shape[:2], moved, hits, change)
    return add_change(image, hits, change, encoding)


def _faces_near(uv: np.ndarray, faces: np.ndarray, size: tuple[int, int], which: np.ndarray,
                hits: TexelHits, reach: int) -> np.ndarray:
    """Faces not in ``which`` whose UV box comes within ``reach`` texels of a hit, found on a
    grid of 16-texel cells (a face far from every hit is never rasterised)."""
    h, w = size
    cell = 16
    gh, gw = -(-h // cell), -(-w // cell)
    grid = np.zeros((gh + 2, gw + 2), dtype=np.int64)
    grid[hits.rows // cell + 1, hits.cols // cell + 1] = 1
    table = grid.cumsum(0).cumsum(1)
    others = np.flatnonzero(~which)
    tri = np.asarray(uv, np.float64)[faces[others]]
    tri = tri - np.floor(tri.mean(axis=1, keepdims=True))
    px, py = tri[..., 0] * w - 0.5, (1.0 - tri[..., 1]) * h - 0.5
    c0 = np.clip((px.min(1) - reach) // cell + 1, 0, gw + 1).astype(np.int64)
    c1 = np.clip((px.max(1) + reach) // cell + 1, 0, gw + 1).astype(np.int64)
    r0 = np.clip((py.min(1) - reach) // cell + 1, 0, gh + 1).astype(np.int64)
    r1 = np.clip((py.max(1) + reach) // cell + 1, 0, gh + 1).astype(np.int64)

    def at(r, c):
        return np.where((r >= 0) & (c >= 0), table[np.maximum(r, 0), np.maximum(c, 0)], 0)

    count = at(r1, c1) - at(r0 - 1, c1) - at(r1, c0 - 1) + at(r0 - 1, c0 - 1)
    return others[count > 0]


def _pad_gutter(uv: np.ndarray, faces: np.ndarray, size: tuple[int, int], which: np.ndarray,
                hits: TexelHits, change: np.ndarray, rings: int = GUTTER_RINGS
                ) -> tuple[TexelHits, np.ndarray]:
    """The change carried ``rings`` texels into the empty gutter around the hit charts (texels
    on no face), so bilinear filtering at a chart's edge does not blend in the unstyled
    colour; a texel on any other face is never touched."""
    if not len(hits):
        return hits, change
    h, w = size
    near = _faces_near(uv, faces, size, which, hits, rings + 1)
    other = uv_texel_hits(uv, faces, size, near)
    blocked = np.zeros(h * w, dtype=bool)
    blocked[other.rows * w + other.cols] = True
    flat, first = np.unique(hits.rows * w + hits.cols, return_index=True)
    blocked[flat] = True
    values = change[first]
    new_flat, new_values = [], []
    for _ in range(rings):
        r, c = flat // w, flat % w
        cand, src = [], []
        for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            rr, cc = r + dr, c + dc
            ok = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
            cand.append(rr[ok] * w + cc[ok])
            src.append(np.flatnonzero(ok))
        cand, src = np.concatenate(cand), np.concatenate(src)
        keep = ~blocked[cand]
        cand, pick = np.unique(cand[keep], return_index=True)
        if not len(cand):
            break
        flat, values = cand, values[src[keep][pick]]
        blocked[flat] = True
        new_flat.append(flat)
        new_values.append(values)
    if not new_flat:
        return hits, change
    added = np.concatenate(new_flat)
    padded = TexelHits(np.concatenate([hits.rows, added // w]),
                       np.concatenate([hits.cols, added % w]),
                       np.concatenate([hits.face, np.full(len(added), -1)]),
                       np.concatenate([hits.bary, np.zeros((len(added), 3))]))
    return padded, np.concatenate([change, *new_values])


def high_frequency_energy(image: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Variance of the 4-neighbour Laplacian of the image's luma (sRGB values in [0, 1]) over
    the texels of ``mask`` whose four neighbours are in it too (so chart edges do not count)."""
    img = np.asarray(image[:, :, :3], dtype=np.float64) / 255.0
    y = img @ np.array([0.2126, 0.7152, 0.0722])
    lap = (-4 * y[1:-1, 1:-1] + y[:-2, 1:-1] + y[2:, 1:-1] + y[1:-1, :-2] + y[1:-1, 2:])
    keep = np.ones_like(lap, dtype=bool)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        keep = (m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:])
    if not keep.any():
        raise ValueError("the mask holds no texel with all four neighbours inside it")
    return float(lap[keep].var())


# --------------------------------------------------------------------------------------------
# writers


def png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image[:, :, :3], dtype=np.uint8)).save(
        buf, format="PNG", compress_level=4)
    return buf.getvalue()


def textured_glb_bytes(scene, image: np.ndarray, png: bytes | None = None) -> bytes:
    """The scene's mesh (the input's frame, turned upright by the node) with ``image`` as its
    base-colour texture on the scene's own UVs."""
    from lasst.scene.export import glb_bytes, scene_to_y_up

    if scene.texture is None:
        raise ValueError("the scene has no UVs to put a texture on")
    return glb_bytes(scene.input_vertices(), scene.faces, uv=scene.texture.uv,
                     texture_png=png if png is not None else png_bytes(image),
                     to_y_up=scene_to_y_up(scene))


def _obj_text(vertices: np.ndarray, uv: np.ndarray, faces: np.ndarray, mtl: str) -> str:
    n, m = len(vertices), len(faces)
    head = f"# styled texture: {n} vertices, {m} faces\nmtllib {mtl}\nusemtl styled\n"
    vtext = ("v %.9g %.9g %.9g\n" * n) % tuple(np.asarray(vertices, np.float64).ravel().tolist())
    ttext = ("vt %.9g %.9g\n" * n) % tuple(np.asarray(uv, np.float64).ravel().tolist())
    idx = np.repeat(np.asarray(faces, dtype=np.int64) + 1, 2, axis=1)
    ftext = ("f %d/%d %d/%d %d/%d\n" * m) % tuple(idx.ravel().tolist())
    return head + vtext + ttext + ftext


def write_textured_outputs(directory: str | os.PathLike, scene, image: np.ndarray) -> list[Path]:
    """:data:`TEXTURED_FILES` in ``directory``: the GLB and the OBJ + MTL + PNG, every one
    written to a temporary name and renamed; returns their paths."""
    if scene.texture is None:
        raise ValueError("the scene has no UVs to put a texture on")
    if image.shape[:2] != scene.texture.image.shape[:2]:
        raise ValueError(f"the styled texture is {image.shape[1]}x{image.shape[0]}; the scan's "
                         f"is {scene.texture.image.shape[1]}x{scene.texture.image.shape[0]}")
    directory = Path(directory)
    png = png_bytes(image)
    paths = {k: directory / v for k, v in TEXTURED_FILES.items()}
    for key, data in (("png", png), ("glb", textured_glb_bytes(scene, image, png))):
        with atomic_open(paths[key], "wb") as fh:
            fh.write(data)
    mtl = (f"newmtl styled\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\n"
           f"map_Kd {TEXTURED_FILES['png']}\n")
    with atomic_open(paths["mtl"], "w", encoding="ascii", newline="\n") as fh:
        fh.write(mtl)
    with atomic_open(paths["obj"], "w", encoding="ascii", newline="\n") as fh:
        fh.write(_obj_text(scene.input_vertices(), scene.texture.uv, scene.faces,
                           TEXTURED_FILES["mtl"]))
    return [paths[k] for k in ("glb", "obj", "mtl", "png")]


def resample_textured_glb(data: bytes, size: int) -> bytes:
    """A GLB whose every image is resampled (Lanczos) to ``size`` x ``size`` PNG; the rest of
    the file is kept, its buffer views laid out again. A GLB without images comes back as it
    is. For comparisons where a texture's size must not tell two files apart."""
    from PIL import Image

    from lasst.scene.export import _CHUNK_BIN, _CHUNK_JSON, GLB_MAGIC, JSON_BLOCK, parse_glb

    if not isinstance(size, int) or not 1 <= size <= 16384:
        raise ValueError(f"size must be a whole number of texels from 1 to 16384, got {size!r}")
    doc, binary = parse_glb(data)
    images = doc.get("images") or []
    if not images:
        return bytes(data)
    views = doc.get("bufferViews") or []
    chunks = [binary[v.get("byteOffset", 0):v.get("byteOffset", 0) + v["byteLength"]]
              for v in views]
    for image in images:
        if "bufferView" not in image:
            raise ValueError("a GLB image outside its binary chunk cannot be resampled")
        with Image.open(io.BytesIO(chunks[image["bufferView"]])) as im:
            resized = im.convert("RGB").resize((size, size), Image.Resampling.LANCZOS)
        chunks[image["bufferView"]] = png_bytes(np.asarray(resized))
        image["mimeType"] = "image/png"
    offset, parts = 0, []
    for view, chunk in zip(views, chunks):
        view["byteOffset"], view["byteLength"] = offset, len(chunk)
        parts.append(chunk + b"\0" * (-len(chunk) % 4))
        offset += len(parts[-1])
    out_bin = b"".join(parts)
    doc["buffers"] = [{"byteLength": len(out_bin)}]
    raw = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    json_chunk = raw + b" " * (-len(raw) % JSON_BLOCK)
    total = 12 + 8 + len(json_chunk) + 8 + len(out_bin)
    return b"".join([struct.pack("<III", GLB_MAGIC, 2, total),
                     struct.pack("<II", len(json_chunk), _CHUNK_JSON), json_chunk,
                     struct.pack("<II", len(out_bin), _CHUNK_BIN), out_bin])
