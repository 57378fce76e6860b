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
import tempfile
from pathlib import Path

import numpy as np

GLB_MAGIC = 0x46546C67  # "glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942


class MeshExportError(ValueError):
    """The source mesh cannot be turned into a viewer asset."""


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (n,3) float64, triangle faces (m,3) int64 (0-based), colours (n,3) float32.

    Accepts ``v x y z [r g b]`` and ``f`` lines with ``a``, ``a/b``, ``a/b/c`` or ``a//c``
    indices, negative (relative) indices, and polygons (fan-triangulated). Vertices without a
    colour are grey. Raises ``MeshExportError`` with a clear sentence on malformed files.
    """
    path = Path(path)
    verts: list[list[float]] = []
    cols: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
    any_color = False
    try:
        fh = path.open("r", encoding="utf-8", errors="replace")
    except OSError as exc:
        raise MeshExportError(f"cannot open mesh {path.name}: {exc.strerror}") from exc
    with fh:
        for lineno, line in enumerate(fh, 1):
            if line.startswith("v "):
                parts = line.split()
                try:
                    nums = [float(x) for x in parts[1:]]
                except ValueError as exc:
                    raise MeshExportError(f"{path.name} line {lineno}: bad vertex") from exc
                if len(nums) >= 6:
                    verts.append(nums[:3])
                    cols.append(nums[3:6])
                    any_color = True
                elif len(nums) >= 3:
                    verts.append(nums[:3])
                    cols.append([0.7, 0.7, 0.7])
                else:
                    raise MeshExportError(f"{path.name} line {lineno}: vertex with fewer than 3 coordinates")
            elif line.startswith("f "):
                idx = []
                nverts = len(verts)
                for tok in line.split()[1:]:
                    head = tok.split("/", 1)[0]
                    try:
                        i = int(head)
                    except ValueError as exc:
                        raise MeshExportError(f"{path.name} line {lineno}: bad face index") from exc
                    i = i - 1 if i > 0 else nverts + i
                    idx.append(i)
                if len(idx) < 3:
                    raise MeshExportError(f"{path.name} line {lineno}: face with fewer than 3 vertices")
                for j in range(1, len(idx) - 1):
                    faces.append((idx[0], idx[j], idx[j + 1]))
    if not verts:
        raise MeshExportError(f"{path.name} has no vertices")
    if not faces:
        raise MeshExportError(f"{path.name} has no faces")
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    c = np.asarray(cols, dtype=np.float32)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshExportError(f"{path.name} has face indices outside the vertex list")
    if any_color and c.max() > 1.0 + 1e-6:
        c = c / 255.0  # some writers use 0-255
    return v, f, np.clip(c, 0.0, 1.0)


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
        "asset": {"version": "2.0", "generator": "lasst study_app"},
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
    json_b = _pad(json.dumps(gltf, separators=(",", ":")).encode("utf-8"), b" ")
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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as raw:
            with gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=level, mtime=0) as gz:
                gz.write(payload)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def obj_to_glb_gz(obj_path: str | os.PathLike, out_path: str | os.PathLike) -> Path:
    """Convert a result OBJ to a gzip-compressed GLB at ``out_path`` (atomic)."""
    v, f, c = read_obj(obj_path)
    out = Path(out_path)
    write_gz_atomic(out, glb_bytes(v, f, c))
    return out
