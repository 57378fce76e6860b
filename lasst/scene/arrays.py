"""Array conversions the readers share: colour channels to [0, 1], polygons to triangles, labels to int."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lasst.scene.container import SceneError


def _colour_array(channels: list[np.ndarray], source: Path) -> np.ndarray:
    """``(n, 3) float32`` in [0,1] from three channel arrays of any dtype."""
    stacked = np.stack(channels, axis=1)
    if stacked.dtype.kind in "iu":
        top = 255.0 if stacked.dtype.itemsize == 1 else float(np.iinfo(stacked.dtype).max)
        if stacked.dtype.itemsize > 1 and stacked.size and stacked.max() <= 255:
            top = 255.0
        return (stacked.astype(np.float64) / top).astype(np.float32)
    col = stacked.astype(np.float64)
    if not np.isfinite(col).all():
        raise SceneError(f"{source}: vertex colours contain NaN or infinite values")
    if col.size and col.max() > 1.0 + 1e-6:
        if col.max() <= 255.0 + 1e-6:
            col = col / 255.0
        else:
            raise SceneError(
                f"{source}: float vertex colours must lie in [0, 1] (or 0-255), "
                f"got maximum {col.max():.4g}"
            )
    if col.size and col.min() < -1e-6:
        raise SceneError(f"{source}: vertex colours must not be negative, got {col.min():.4g}")
    return np.clip(col, 0.0, 1.0).astype(np.float32)


def _int_labels(values: np.ndarray, source: Path, what: str) -> np.ndarray:
    if values.dtype.kind in "iu":
        return values.astype(np.int64)
    vals = values.astype(np.float64)
    if not np.isfinite(vals).all() or np.any(np.mod(vals, 1) != 0):
        raise SceneError(f"{source}: {what} must be integers, got non-integer values")
    return vals.astype(np.int64)


def _triangulate(flat: np.ndarray, counts: np.ndarray, source: Path, base: int = 0) -> np.ndarray:
    """Fan-triangulate polygons given as concatenated indices ``flat`` and ``counts`` per polygon.

    Returns ``(sum(counts - 2), 3) int64`` triangles, in polygon order.
    """
    counts = counts.astype(np.int64)
    if counts.size and counts.min() < 3:
        bad = int(np.flatnonzero(counts < 3)[0])
        raise SceneError(
            f"{source}: face {bad + base} has {int(counts[bad])} vertices; a face needs at least 3"
        )
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = counts - 2
    owner = np.repeat(np.arange(counts.size), ntri)
    within = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    s = starts[owner]
    return np.stack([flat[s], flat[s + within + 1], flat[s + within + 2]], axis=1).astype(np.int64)


def _check_count(lab: np.ndarray, n: int, source: Path) -> None:
    if lab.shape[0] != n:
        raise SceneError(f"{source} has {lab.shape[0]} labels but the mesh has {n} vertices")
