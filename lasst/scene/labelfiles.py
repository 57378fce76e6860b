"""Per-vertex label files: ``.npy`` arrays and text files with one integer per vertex."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from lasst.scene.arrays import _check_count, _int_labels
from lasst.scene.container import SceneError

# The sidecar `lasst label` writes beside a label file: how its labels were predicted.
SIDECAR_FORMAT = "lasst-predicted-labels/1"


def sidecar_path(labels_path: str | os.PathLike) -> Path:
    """Where the sidecar of a label file lives: ``labels.txt`` -> ``labels.txt.json``."""
    p = Path(labels_path)
    return p.with_name(p.name + ".json")


def read_label_sidecar(labels_path: str | os.PathLike) -> dict | None:
    """The sidecar of a label file (None when it has none): how its labels were predicted."""
    side = sidecar_path(labels_path)
    if not side.is_file():
        return None
    try:
        data = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise SceneError(f"{side} is not a readable label sidecar ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != SIDECAR_FORMAT:
        raise SceneError(f"{side} is not a lasst label sidecar (format {SIDECAR_FORMAT})")
    return data


def _read_label_array(p: Path, n: int) -> np.ndarray:
    """Labels ``(n,) int64`` from ``.npy`` or a text file (one integer per line)."""
    if p.suffix.lower() == ".npy":
        try:
            arr = np.load(p, allow_pickle=False)
        except Exception as e:  # noqa: BLE001
            raise SceneError(
                f"{p} is not a readable .npy label array (not a NumPy file, or it holds "
                f"pickled objects: {type(e).__name__})"
            ) from None
        arr = np.asarray(arr)
        if arr.ndim == 2 and 1 in arr.shape:
            arr = arr.reshape(-1)
        if arr.ndim != 1:
            raise SceneError(f"{p} must hold a 1-D label array, got shape {arr.shape}")
        if arr.dtype.kind not in "iuf":
            raise SceneError(f"{p} must hold integer labels, got dtype {arr.dtype}")
        lab = _int_labels(arr, p, "labels")
    else:
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise SceneError(f"cannot read label file {p}: {e.strerror or e}") from None
        try:
            if b"\x00" in raw[:4096]:
                raise UnicodeDecodeError("utf-8", raw[:1], 0, 1, "NUL byte")
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise SceneError(
                f"{p} is not a text label file (binary data); give one integer per line (.txt) "
                "or a NumPy .npy array"
            ) from None
        lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
        tokens = [t for ln in lines if ln for t in re.split(r"[\s,;]+", ln) if t]
        try:
            lab = np.array(tokens, dtype=np.int64)
        except (ValueError, OverflowError):
            lab = None
        if lab is None:
            vals = []
            for i, t in enumerate(tokens):
                try:
                    x = float(t)
                except ValueError:
                    raise SceneError(
                        f"{p}: label {i + 1} is not an integer, got {t[:30]!r}"
                    ) from None
                if not np.isfinite(x) or x != int(x):
                    raise SceneError(f"{p}: label {i + 1} is not an integer, got {t[:30]!r}")
                if abs(x) > 2**62:
                    raise SceneError(f"{p}: label {i + 1} is out of range (NYU40 ids are "
                                     f"0-40), got {t[:30]!r}")
                vals.append(int(x))
            lab = np.array(vals, dtype=np.int64)
    _check_count(lab, n, p)
    return lab
