"""Vertex colours alone, as the study's trials send them: 8-bit sRGB, 3 bytes per vertex in the
scene's vertex order, nothing else.

A room's geometry travels once (a GLB from :func:`lasst.scene.export.scene_glb_bytes`); each
result of that room is then only its colours. The payload's length is ``3 * n_vertices`` for
every result of one room, so its size can say nothing of how the colours were made.
"""
from __future__ import annotations

import numpy as np

BYTES_PER_VERTEX = 3


def color_payload(colors: np.ndarray) -> bytes:
    """``colors`` (sRGB in [0, 1], shape ``(n, 3)``) as ``3 n`` bytes, rounded to 8 bits."""
    c = np.asarray(colors, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 3:
        raise ValueError(f"colors must have shape (n, 3), got {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError("colors must be finite, got NaN or infinite values")
    return np.rint(np.clip(c, 0.0, 1.0) * 255.0).astype(np.uint8).tobytes()


def read_color_payload(data: bytes, n_vertices: int) -> np.ndarray:
    """The sRGB colours (float32 in [0, 1]) of a payload for a room of ``n_vertices``."""
    if len(data) != BYTES_PER_VERTEX * n_vertices:
        raise ValueError(f"a colour payload for {n_vertices} vertices has "
                         f"{BYTES_PER_VERTEX * n_vertices} bytes, got {len(data)}")
    return (np.frombuffer(data, dtype=np.uint8).reshape(-1, 3) / 255.0).astype(np.float32)
