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
