"""Meshes for the study viewer: binary glTF (GLB) with vertex colours, gzip-compressed on disk.

The job API keeps OBJ as its download format; the viewer gets a GLB built from the same OBJ
(``v x y z r g b`` lines as ``lasst.scene.write_obj`` writes them, colours in [0, 1] sRGB).
glTF stores vertex colours in linear space, so colours are converted; they are stored as
normalised unsigned shorts (RGBA, 4-byte aligned as the spec requires), positions as float32,
indices as uint32. The viewer computes normals itself.
"""

from __future__ import annotations

import gzip
import json
import os
import struct
from pathlib import Path

import numpy as np

from lasst.atomic import atomic_open
from lasst.scene import SceneError
from lasst.scene import read_obj as scene_read_obj

GLB_MAGIC = 0x46546C67  # "glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
JSON_BLOCK = 1024


class MeshExportError(ValueError):
    """The source mesh cannot be turned into a viewer asset."""


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (n,3) float64, triangle faces (m,3) int64 (0-based), colours (n,3) float32.

    The library's OBJ reader (any `v x y z [r g b]` and `f` syntax, polygons fan-triangulated);
    vertices without colours are grey. Raises ``MeshExportError`` on a missing or malformed file.
    """
    try:
        v, f, c = scene_read_obj(path)
    except SceneError as exc:
        raise MeshExportError(str(exc)) from exc
    if len(f) == 0:
        raise MeshExportError(f"{Path(path).name} has no faces")
    if c is None:
        c = np.full((len(v), 3), 0.7, dtype=np.float32)
    return v, f, c


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _pad(b: bytes, fill: bytes) -> bytes:
    return b + fill * ((4 - len(b) % 4) % 4)


def glb_bytes(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> bytes:
    """A GLB with one triangle mesh: POSITION float32, COLOR_0 (linear) uint16 RGBA, uint32 indices."""
    v = np.ascontiguousarray(vertices, dtype="<f4").reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype="<u4").reshape(-1, 3)
    c = np.asarray(colors).reshape(-1, 3)
    if len(v) == 0 or len(f) == 0:
        raise MeshExportError("mesh has no vertices or no faces")
    if len(c) != len(v):
        raise MeshExportError("colour count differs from vertex count")
    if not np.isfinite(v).all():
        raise MeshExportError("mesh has non-finite vertex coordinates")
    if int(f.max()) >= len(v):
        raise MeshExportError("face index out of range")
    lin = np.round(srgb_to_linear(c) * 65535.0).astype("<u2")
    rgba = np.empty((len(v), 4), dtype="<u2")
    rgba[:, :3] = lin
    rgba[:, 3] = 65535
    pos_b, col_b, idx_b = v.tobytes(), rgba.tobytes(), f.tobytes()
    offsets = [0, len(pos_b), len(pos_b) + len(col_b)]
    binary = pos_b + col_b + idx_b
    gltf = {
        "asset": {"version": "2.0", "generator": "study viewer"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1},
                                    "indices": 2, "mode": 4}]}],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": offsets[0], "byteLength": len(pos_b), "target": 34962},
            {"buffer": 0, "byteOffset": offsets[1], "byteLength": len(col_b), "target": 34962},
            {"buffer": 0, "byteOffset": offsets[2], "byteLength": len(idx_b), "target": 34963},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(v), "type": "VEC3",
             "min": [float(x) for x in v.min(axis=0)], "max": [float(x) for x in v.max(axis=0)]},
            {"bufferView": 1, "componentType": 5123, "normalized": True, "count": len(v),
             "type": "VEC4"},
            {"bufferView": 2, "componentType": 5125, "count": int(f.size), "type": "SCALAR"},
        ],
    }
    # The JSON chunk is padded to a whole number of JSON_BLOCK bytes: the text of the accessors'
    # bounds varies by a few characters between meshes of one room, its size then does not.
    json_raw = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    json_b = json_raw + b" " * (-len(json_raw) % JSON_BLOCK)
    bin_b = _pad(binary, b"\x00")
    total = 12 + 8 + len(json_b) + 8 + len(bin_b)
    return b"".join([
        struct.pack("<III", GLB_MAGIC, 2, total),
        struct.pack("<II", len(json_b), CHUNK_JSON), json_b,
        struct.pack("<II", len(bin_b), CHUNK_BIN), bin_b,
    ])


def parse_glb(data: bytes) -> tuple[dict, bytes]:
    """The JSON and binary chunks of a GLB (used by tests and for sanity checks)."""
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC or version != 2 or total != len(data):
        raise MeshExportError("not a glTF 2.0 binary")
    jlen, jtype = struct.unpack_from("<II", data, 12)
    if jtype != CHUNK_JSON:
        raise MeshExportError("first GLB chunk is not JSON")
    doc = json.loads(data[20:20 + jlen])
    off = 20 + jlen
    blen, btype = struct.unpack_from("<II", data, off)
    if btype != CHUNK_BIN:
        raise MeshExportError("second GLB chunk is not binary")
    return doc, data[off + 8: off + 8 + blen]


def write_gz_atomic(path: Path, payload: bytes, level: int = 6) -> None:
    """Write gzip(payload) to ``path`` via a temporary file and rename."""
    with atomic_open(path, "wb") as raw:
        with gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=level, mtime=0) as gz:
            gz.write(payload)


def obj_to_glb_gz(obj_path: str | os.PathLike, out_path: str | os.PathLike) -> Path:
    """Convert a result OBJ to a gzip-compressed GLB at ``out_path`` (atomic)."""
    v, f, c = read_obj(obj_path)
    out = Path(out_path)
    write_gz_atomic(out, glb_bytes(v, f, c))
    return out
