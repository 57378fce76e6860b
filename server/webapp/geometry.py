"""Meshes for the browser in one compact binary block (a few bytes per vertex, no text parsing).

Layout, little-endian, every array starting on a 4-byte boundary::

    b"LSM1"  u32 vertices  u32 faces  u32 flags (bit 0: labels present)
    f32[vertices*3]  positions, centred on the bounding box and scaled into the unit ball
    u8 [vertices*3]  colours (sRGB, 0-255), padded to 4 bytes
    u16[vertices]    NYU40 labels (only with bit 0), padded to 4 bytes
    u32[faces*3]     triangle vertex indices

A result's colours alone (same vertex order as its scene) are ``b"LSC1" u32 vertices`` then the
``u8[vertices*3]`` block: the job page fetches the scene once and recolours it.
"""
from __future__ import annotations

import gzip
import struct

import numpy as np

MESH_MAGIC = b"LSM1"
COLORS_MAGIC = b"LSC1"


def _pad4(b: bytes) -> bytes:
    return b + b"\0" * (-len(b) % 4)


def unit_positions(vertices: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    centred = v - (lo + hi) / 2
    radius = float(np.linalg.norm(centred, axis=1).max()) or 1.0
    return (centred / radius).astype("<f4")


def colors_u8(colors: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(colors, dtype=np.float64) * 255), 0, 255).astype(np.uint8)


def pack_mesh(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
              labels: np.ndarray | None) -> bytes:
    n, m = len(vertices), len(faces)
    if labels is not None and len(labels) != n:
        raise ValueError(f"labels must have one entry per vertex ({n}), got {len(labels)}")
    parts = [MESH_MAGIC, struct.pack("<III", n, m, 1 if labels is not None else 0),
             unit_positions(vertices).tobytes(), _pad4(colors_u8(colors).tobytes())]
    if labels is not None:
        parts.append(_pad4(np.asarray(labels).astype("<u2").tobytes()))
    parts.append(np.asarray(faces).astype("<u4").tobytes())
    return b"".join(parts)


def pack_colors(colors: np.ndarray) -> bytes:
    return COLORS_MAGIC + struct.pack("<I", len(colors)) + _pad4(colors_u8(colors).tobytes())


def gzipped(data: bytes) -> bytes:
    return gzip.compress(data, compresslevel=5, mtime=0)
