"""OBJ reader: ``v x y z [r g b]`` lines, ``v/vt/vn`` faces and polygons, plus a label file beside it."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from lasst.scene.arrays import _colour_array, _triangulate
from lasst.scene.budgets import (DECODED_NUMBER_BYTES, UNBOUNDED, LoadBudget, check_decoded,
                                 check_faces, check_vertices)
from lasst.scene.container import Scene, SceneError, _assemble, _check_label_range
from lasst.scene.labelfiles import _read_label_array
from lasst.scene.ply import _read_label_ply


#: The most numbers a ``v`` line has: ``x y z r g b a`` (``x y z w`` and ``x y z r g b`` fewer).
MAX_VERTEX_NUMBERS = 7


def _parse_obj(
    p: Path, warnings: list[str] | None = None, budget: LoadBudget | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(vertices (n,3) float64, faces (m,3) int64 0-based, colors (n,3) float32 or None)``.

    Vertex lines may be ``v x y z``, ``v x y z w`` or ``v x y z r g b``; faces may use
    ``a/b/c`` syntax, negative (relative) indices and polygons (fan-triangulated). ``budget``
    bounds the vertices, the faces and the numbers (x 8 bytes) read, counted before any array
    is made.
    """
    budget = budget or UNBOUNDED
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise SceneError(f"cannot read {p}: {e.strerror or e}") from None
    if b"\x00" in raw[:65536]:
        raise SceneError(f"{p} is not a mesh: binary data, expected a text OBJ file")
    text = raw.decode("utf-8", errors="replace")
    vlines: list[str] = []
    flines: list[str] = []
    fbefore: list[int] = []  # vertices defined before each face line (for relative indices)
    relative = "f -" in text or " -" in text
    for ln in text.splitlines():
        ln = ln.strip()
        if ln.startswith("v ") or ln.startswith("v\t"):
            vlines.append(ln[2:])
        elif ln.startswith("f ") or ln.startswith("f\t"):
            flines.append(ln[2:])
            if relative:
                fbefore.append(len(vlines))
    if not vlines:
        raise SceneError(f"{p} is not a mesh: it contains no vertex ('v x y z') lines")
    vcount = np.fromiter((len(s.split()) for s in vlines), dtype=np.int64, count=len(vlines))
    if vcount.max() > MAX_VERTEX_NUMBERS:
        bad = int(np.argmax(vcount))
        raise SceneError(f"{p}: vertex {bad + 1} has {int(vcount[bad]):,} numbers; a 'v' line "
                         f"has 3 to {MAX_VERTEX_NUMBERS} (x y z, then w or r g b)")
    check_vertices(len(vlines), budget, p.name)
    check_decoded(int(vcount.sum()) * DECODED_NUMBER_BYTES, budget, p.name, " (its vertices)")
    try:
        vals = np.array(" ".join(vlines).split(), dtype=np.float64)
    except ValueError:
        bad = next(i for i, s in enumerate(vlines) if not _parses_as(s, float))
        raise SceneError(f"{p}: vertex {bad + 1} is not numeric: 'v {vlines[bad][:60]}'") from None
    n = len(vlines)
    if np.all(vcount == vcount[0]):
        k = int(vcount[0])
        table = vals.reshape(n, k)
    else:
        k = int(vcount.max())
        table = np.full((n, k), np.nan)
        starts = np.concatenate([[0], np.cumsum(vcount)[:-1]])
        for i in range(k):
            has = vcount > i
            table[has, i] = vals[starts[has] + i]
    if vcount.min() < 3:
        bad = int(np.flatnonzero(vcount < 3)[0])
        raise SceneError(f"{p}: vertex {bad + 1} has {int(vcount[bad])} coordinates; 3 are needed")
    vertices = table[:, :3].copy()
    if text.startswith("# lasst OBJ") and "(float32 coordinates)" in text[:200]:
        # our writer printed float32 values with 9 significant digits: restore them exactly
        vertices = vertices.astype(np.float32).astype(np.float64)
    colours = None
    partial_colours = False
    if vcount.min() >= 6:
        colours = _colour_array([table[:, 3], table[:, 4], table[:, 5]], p)
    elif vcount.max() >= 6:
        partial_colours = True
    if not flines:
        raise SceneError(f"{p} has {n} vertices but no faces ('f' lines), so it is not a mesh")
    joined = re.sub(r"/\S*", "", "\n".join(flines))
    frows = joined.split("\n")
    fcount = np.fromiter((len(s.split()) for s in frows), dtype=np.int64, count=len(frows))
    check_faces(int(np.maximum(fcount - 2, 1).sum()), budget, p.name)
    check_decoded(int(vcount.sum() + fcount.sum()) * DECODED_NUMBER_BYTES, budget, p.name,
                  " (its vertices and faces)")
    try:
        flat = np.array(joined.split(), dtype=np.int64)
    except ValueError:
        bad = next(i for i, s in enumerate(frows) if not _parses_as(s, int))
        raise SceneError(f"{p}: face {bad + 1} has a non-integer index: 'f {flines[bad][:60]}'") from None
    except OverflowError:
        bad = next(i for i, s in enumerate(frows) if any(abs(int(x)) >= 2**63 for x in s.split()))
        raise SceneError(f"{p}: face {bad + 1} uses a vertex index beyond any mesh's: "
                         f"'f {flines[bad][:60]}'") from None
    if np.any(flat == 0):
        raise SceneError(f"{p}: face index 0 is invalid (OBJ indices start at 1)")
    if np.any(flat < 0):
        before = np.repeat(np.asarray(fbefore, dtype=np.int64), fcount)
        flat = np.where(flat < 0, before + flat + 1, flat)
        if np.any(flat < 1):
            raise SceneError(f"{p}: a relative face index points before the first vertex")
    if flat.max() > n:
        bad = int(flat.max())
        face = int(np.repeat(np.arange(len(frows)), fcount)[np.argmax(flat)])
        raise SceneError(
            f"{p}: face {face + 1} uses vertex index {bad}, but the file defines only {n} vertices"
        )
    flat = flat - 1
    if np.all(fcount == 3):
        faces = flat.reshape(-1, 3)
    else:
        faces = _triangulate(flat, fcount, p, base=1)
    if partial_colours and warnings is not None:
        warnings.append(
            f"{p.name}: only some 'v' lines carry r g b colours; all colours were ignored"
        )
    return vertices, faces.astype(np.int64), colours


def _parses_as(s: str, kind: type) -> bool:
    """Whether every whitespace-separated token of `s` parses as `kind` (float or int)."""
    try:
        [kind(x) for x in s.split()]
    except ValueError:
        return False
    return True


_OBJ_LABEL_SUFFIXES = (".labels.txt", ".labels.npy", "_labels.txt", "_labels.npy", ".txt", ".npy")


def _load_obj_scene(p: Path, label_path: Path | None, budget: LoadBudget | None = None) -> Scene:
    warnings: list[str] = []
    vertices, faces, colours = _parse_obj(p, warnings, budget)
    n = vertices.shape[0]
    if label_path is None:
        for suf in _OBJ_LABEL_SUFFIXES:
            q = p.with_name(p.stem + suf)
            if q.is_file():
                label_path = q
                break
    if label_path is None:
        labels = np.zeros(n, dtype=np.int64)
        warnings.append(
            f"no label file found for {p.name} (looked for {p.stem}.labels.txt / .npy); "
            "every vertex is unlabelled (0)"
        )
    elif label_path.suffix.lower() == ".ply":
        labels, _, lab_n = _read_label_ply(label_path)
        if lab_n != n:
            raise SceneError(f"{label_path} has {lab_n} labels but the mesh has {n} vertices")
    elif label_path.suffix.lower() == ".xml":
        raise SceneError(
            f"{label_path} is a SceneNN annotation, which needs the SceneNN PLY (with instance "
            "ids), not an OBJ"
        )
    else:
        labels = _read_label_array(label_path, n)
    if label_path is not None:
        _check_label_range(labels, str(label_path))
    return _assemble(vertices, faces, colours, labels, p, warnings)


def read_obj(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read an OBJ (ours or any) back.

    Returns ``(vertices (n,3) float64, faces (m,3) int64 0-based, colors (n,3) float32 in [0,1]
    or None when the file has no vertex colours)``. Vertex order is the file's order. Raises
    :class:`SceneError` on a missing or malformed file.
    """
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"OBJ file not found: {p}")
    return _parse_obj(p)


def read_obj_colors(path: str | os.PathLike) -> np.ndarray:
    """Vertex colours ``(n,3) float32`` of an OBJ with ``v x y z r g b`` lines (SceneError if none)."""
    _, _, colours = read_obj(path)
    if colours is None:
        raise SceneError(f"{path} has no vertex colours (expected 'v x y z r g b' lines)")
    return colours
