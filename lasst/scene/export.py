"""Writers of a stylised scene, each all-or-nothing (temporary file, then rename)."""

from __future__ import annotations

import io
import json
import os
import struct
from pathlib import Path

import numpy as np

from lasst.atomic import atomic_open
from lasst.output_files import MESH_FORMATS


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

BAKED_FILE = "scene_textured.glb"


def check_formats(formats: str | list[str] | tuple[str, ...]) -> list[str]:
    """``"glb,ply"`` or a list -> the list of format names; ``ValueError`` for an unknown one."""
    items = formats.split(",") if isinstance(formats, str) else list(formats)
    out = []
    for item in (str(i).strip().lower().lstrip(".") for i in items):
        if not item:
            continue
        if item not in MESH_FORMATS:
            raise ValueError(f"unknown output format {item!r}; choose from "
                             f"{', '.join(MESH_FORMATS)}")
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


# --------------------------------------------------------------------------------------------
# GLB: the one writer of binary glTF (the CLI's exports, the service's and the study's viewers)

GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
#: The JSON chunk is padded to a whole number of these bytes: the text of the accessors' bounds
#: differs by a few characters between meshes, so its length would otherwise tell them apart
#: (the study's viewer must not reveal a condition through a file's size).
JSON_BLOCK = 1024
#: The custom vertex attribute holding each vertex's NYU40 id (float32, exact below 2**24):
#: glTF leaves attributes starting with an underscore to the application; three.js's loader
#: names it ``_label`` on the geometry.
LABEL_ATTRIBUTE = "_LABEL"
#: glTF is y-up; lasst's scene frame is z-up: x stays, z becomes y, y becomes -z.
Y_UP_FROM_SCENE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _glb_inputs(vertices, faces, colors, labels, uv):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must have shape (n, 3) with n > 0, got {v.shape}")
    n = len(v)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"faces must have shape (m, 3) with m > 0, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must hold integer vertex indices, got dtype {f.dtype}")
    if f.min() < 0 or f.max() >= n:
        raise ValueError(f"face indices must lie in 0..{n - 1}, got range {f.min()}..{f.max()}")
    if not np.isfinite(v).all():
        raise ValueError("vertices must be finite, got NaN or infinite values")
    out = {"v": v, "f": f}
    if colors is not None:
        c = np.asarray(colors, dtype=np.float64)
        if c.shape != (n, 3):
            raise ValueError(f"colors must have shape ({n}, 3), got {c.shape}")
        if not np.isfinite(c).all():
            raise ValueError("colors must be finite, got NaN or infinite values")
        out["c"] = np.clip(c, 0.0, 1.0)
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (n,) or not np.issubdtype(lab.dtype, np.integer):
            raise ValueError(f"labels must be ({n},) integers, got {lab.shape} {lab.dtype}")
        if len(lab) and (lab.min() < 0 or lab.max() >= 2 ** 24):
            raise ValueError(f"labels must lie in 0..{2 ** 24 - 1}, got {lab.min()}..{lab.max()}")
        out["labels"] = lab
    if uv is not None:
        t = np.asarray(uv, dtype=np.float64)
        if t.shape != (n, 2) or not np.isfinite(t).all():
            raise ValueError(f"uv must be finite with shape ({n}, 2), got {t.shape}")
        out["uv"] = t
    return out


def glb_bytes(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None, *,
              labels: np.ndarray | None = None, to_y_up: np.ndarray | None = None,
              uv: np.ndarray | None = None, texture_png: bytes | None = None) -> bytes:
    """One triangle mesh as binary glTF 2.0 (GLB), in the vertex order given.

    Args:
        vertices: ``(n, 3)`` coordinates, stored as float32 ``POSITION``.
        faces: ``(m, 3)`` 0-based indices, stored as uint32.
        colors: ``(n, 3)`` sRGB-encoded in [0, 1] (what lasst holds), or None. Stored as
            ``COLOR_0`` in linear light, as glTF defines it, normalised uint16 RGBA (16 bits keep
            the dark tones that 8 linear bits band).
        labels: ``(n,)`` integer ids, stored as the float32 attribute :data:`LABEL_ATTRIBUTE`.
        to_y_up: ``(3, 3)`` rotation from the vertices' frame to glTF's y-up one, written as the
            node's matrix (omitted when it is the identity), so that engines and three.js show
            the room upright while the vertex data stays in the frame given.
        uv: ``(n, 2)`` texture coordinates with v up (OBJ's convention; flipped for glTF),
            with ``texture_png`` the PNG of the base-colour texture.

    The JSON chunk's length is a multiple of :data:`JSON_BLOCK`. Raises ``ValueError`` on bad
    shapes or values.
    """
    from lasst.scene.textured import srgb_to_linear

    if (uv is None) != (texture_png is None):
        raise ValueError("uv and texture_png go together: give both or neither")
    x = _glb_inputs(vertices, faces, colors, labels, uv)
    v32 = np.ascontiguousarray(x["v"], dtype="<f4")
    n = len(v32)
    blobs: list[bytes] = []
    views: list[dict] = []
    accessors: list[dict] = []

    def add(data: bytes, target: int | None = None) -> int:
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))   # every view starts 4-byte aligned
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        return len(views) - 1

    def accessor(data: np.ndarray, component: int, kind: str, target: int, **extra) -> int:
        accessors.append({"bufferView": add(data.tobytes(), target), "componentType": component,
                          "count": int(len(data)), "type": kind, **extra})
        return len(accessors) - 1

    attributes = {"POSITION": accessor(v32, _FLOAT, "VEC3", _ARRAY_BUFFER,
                                       min=[float(a) for a in v32.min(axis=0)],
                                       max=[float(a) for a in v32.max(axis=0)])}
    if "c" in x:
        rgba = np.full((n, 4), 65535, dtype="<u2")
        rgba[:, :3] = np.round(srgb_to_linear(x["c"]) * 65535.0)
        attributes["COLOR_0"] = accessor(rgba, _USHORT, "VEC4", _ARRAY_BUFFER, normalized=True)
    if "uv" in x:
        st = np.stack([x["uv"][:, 0], 1.0 - x["uv"][:, 1]], axis=1).astype("<f4")
        attributes["TEXCOORD_0"] = accessor(st, _FLOAT, "VEC2", _ARRAY_BUFFER)
    if "labels" in x:
        attributes[LABEL_ATTRIBUTE] = accessor(x["labels"].astype("<f4"), _FLOAT, "SCALAR",
                                               _ARRAY_BUFFER)
    indices = accessor(np.ascontiguousarray(x["f"], dtype="<u4").ravel(), _UINT, "SCALAR",
                       _ELEMENT_ARRAY_BUFFER)
    primitive = {"attributes": attributes, "indices": indices, "mode": 4}
    node: dict = {"mesh": 0}
    if to_y_up is not None:
        r = np.asarray(to_y_up, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-9):
            raise ValueError(f"to_y_up must be a (3, 3) rotation, got {r.tolist()}")
        if not np.allclose(r, np.eye(3), atol=1e-12):
            m = np.eye(4)
            m[:3, :3] = r
            node["matrix"] = [float(a) for a in m.T.ravel()]   # glTF matrices are column-major
    gltf: dict = {
        # A neutral generator name: the study's blindness audit checks the JSON for method names.
        "asset": {"version": "2.0", "generator": "scene export"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [node],
        "meshes": [{"primitives": [primitive]}],
    }
    if texture_png is not None:
        image_view = add(bytes(texture_png))
        gltf.update(
            images=[{"bufferView": image_view, "mimeType": "image/png"}],
            samplers=[{"magFilter": 9729, "minFilter": 9987}],
            textures=[{"sampler": 0, "source": 0}],
            materials=[{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                                                 "metallicFactor": 0.0}}])
        primitive["material"] = 0
    binary = b"".join(blobs)
    gltf.update(buffers=[{"byteLength": len(binary)}], bufferViews=views, accessors=accessors)
    raw = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    json_chunk = raw + b" " * (-len(raw) % JSON_BLOCK)
    total = 12 + 8 + len(json_chunk) + 8 + len(binary)
    return b"".join([struct.pack("<III", GLB_MAGIC, 2, total),
                     struct.pack("<II", len(json_chunk), _CHUNK_JSON), json_chunk,
                     struct.pack("<II", len(binary), _CHUNK_BIN), binary])


def parse_glb(data: bytes) -> tuple[dict, bytes]:
    """The JSON document and the binary chunk of a GLB; ``ValueError`` if it is not one."""
    if len(data) < 28:
        raise ValueError(f"a GLB has at least 28 bytes, got {len(data)}")
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC or version != 2 or total != len(data):
        raise ValueError(f"not a glTF 2.0 binary of {len(data)} bytes (magic {magic:#x}, "
                         f"version {version}, length {total})")
    jlen, jtype = struct.unpack_from("<II", data, 12)
    if jtype != _CHUNK_JSON or 20 + jlen + 8 > len(data):
        raise ValueError("the first GLB chunk is not a JSON chunk within the file")
    doc = json.loads(data[20:20 + jlen])
    off = 20 + jlen
    blen, btype = struct.unpack_from("<II", data, off)
    if btype != _CHUNK_BIN or off + 8 + blen > len(data):
        raise ValueError("the second GLB chunk is not a binary chunk within the file")
    return doc, data[off + 8:off + 8 + blen]


def scene_to_y_up(scene) -> np.ndarray:
    """The rotation from ``scene.input_vertices()``'s frame to glTF's y-up frame."""
    if scene.frame is None:
        return Y_UP_FROM_SCENE
    # input = R scene  ->  world = Y scene = Y R^T input
    return Y_UP_FROM_SCENE @ np.asarray(scene.frame.rotation).T


def scene_glb_bytes(scene, colors: np.ndarray | None = None, labels: bool = True) -> bytes:
    """A scene as GLB: its vertices in the file's own frame, turned upright by the node.

    ``colors`` (sRGB, default the scene's own) are clipped to [0, 1]; ``labels`` adds the
    scene's labels as :data:`LABEL_ATTRIBUTE`. Every GLB of one scene has the same geometry,
    bounds and JSON length whatever its colours.
    """
    c = scene.colors if colors is None else _checked(scene, colors)
    return glb_bytes(scene.input_vertices(), scene.faces, c,
                     labels=np.asarray(scene.labels) if labels else None,
                     to_y_up=scene_to_y_up(scene))


def write_glb(path: str | os.PathLike, scene, colors: np.ndarray) -> Path:
    """One mesh with vertex colours and labels as GLB, in the input's frame, atomically.

    Vertices and faces are the scene's, in its order, turned back into the file's frame
    (``scene.input_vertices()``), so a y-up GLB comes back y-up with the same vertex count; a
    file of another up axis gets the node rotation that stands it upright in glTF's y-up world.
    ``COLOR_0`` holds linear-light values (see :func:`glb_bytes`).
    """
    data = scene_glb_bytes(scene, colors)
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
    png = io.BytesIO()
    Image.fromarray(bake_colors(uv, faces, c, (h, w))).save(png, format="PNG")
    data = glb_bytes(vertices, faces, uv=uv, texture_png=png.getvalue(),
                     to_y_up=scene_to_y_up(scene))
    dest = Path(path)
    with atomic_open(dest, "wb") as fh:
        fh.write(data)
    return dest


def write_result_files(directory: str | os.PathLike, scene, colors: np.ndarray,
                       formats: str | list[str] | tuple[str, ...] = ("glb", "ply"),
                       bake_texture: bool = False) -> list[Path]:
    """Write a stylised result's extra files into ``directory``; returns their paths.

    ``formats`` picks among :data:`MESH_FORMATS` (``scene.obj``, ``scene.glb``,
    ``scene.ply``); ``bake_texture`` adds :data:`BAKED_FILE`. Every file is written to a
    temporary name and renamed, so none is ever half-written.
    """
    names = check_formats(formats)
    c = _checked(scene, colors)
    directory = Path(directory)
    written = []
    for name in names:
        dest = directory / MESH_FORMATS[name]
        if name == "obj":
            written.append(write_obj(dest, scene.input_vertices(), scene.faces, c))
        elif name == "glb":
            written.append(write_glb(dest, scene, c))
        else:
            written.append(write_ply(dest, scene, c))
    if bake_texture:
        written.append(write_baked_glb(directory / BAKED_FILE, scene, c))
    return written
