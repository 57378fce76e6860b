"""Scene loading (every layout of docs/method.md "File layouts") and OBJ writing/reading.

A :class:`Scene` holds one triangle mesh with per-vertex colours and NYU40 labels:

- ``vertices``: ``(n, 3) float64``, original coordinates;
- ``faces``: ``(m, 3) int64``, 0-based vertex indices;
- ``colors``: ``(n, 3) float32`` in [0, 1];
- ``labels``: ``(n,) int64`` NYU40 ids (0 = unlabelled).

:func:`load_scene` accepts

- ScanNet v2: ``*_vh_clean_2.ply`` with the ``*_vh_clean_2.labels.ply`` beside it (found
  automatically, or given as ``labels``);
- the authors' layout: a vertex-only PLY with photo colours and ``uchar label`` next to the
  ``.labels.ply`` that supplies the faces;
- one PLY with colours and a ``label`` / ``semantic`` / ``category_id`` / ``objectId`` property;
- OBJ with ``v x y z [r g b]`` lines (faces may use ``v/vt/vn`` and polygons) plus a label file
  (``.txt`` one integer per line, or ``.npy``);
- SceneNN: a PLY whose ``label`` property holds instance ids, plus the ``.xml`` annotation mapping
  instances (by id, or by instance colour) to ``nyu_class`` names;
- predicted labels as a text file given as ``labels``.

Every problem with the input raises :class:`SceneError` (a ``ValueError``) with one sentence.
"""

from __future__ import annotations

import dataclasses
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lasst.atomic import atomic_open
from lasst.categories import NYU40, nyu_class_to_id

__all__ = [
    "Scene",
    "SceneError",
    "load_scene",
    "load_labels",
    "write_obj",
    "read_obj",
    "read_obj_colors",
    "NO_COLOUR_WARNING",
    "LABEL_PROPERTIES",
]

NO_COLOUR_WARNING = "no vertex colours; styling from grey 0.5 (the paper's 'without prior colour')"
#: Vertex properties read as semantic labels, in order of preference.
LABEL_PROPERTIES = ("label", "semantic", "category_id", "objectId", "nyu40", "nyu40class")
_COLOUR_PROPERTY_SETS = (
    ("red", "green", "blue"),
    ("r", "g", "b"),
    ("diffuse_red", "diffuse_green", "diffuse_blue"),
)
_FACE_PROPERTIES = ("vertex_indices", "vertex_index")
_MAX_LABEL = len(NYU40) - 1


class SceneError(ValueError):
    """A scene file (or label file) cannot be used; the message is one human sentence."""


def _where(source: str) -> str:
    return f"{source}: " if source else ""


@dataclass(frozen=True, eq=False)
class Scene:
    """A labelled, coloured triangle mesh.

    Attributes:
        vertices: ``(n, 3) float64`` original coordinates.
        faces: ``(m, 3) int64`` 0-based vertex indices.
        colors: ``(n, 3) float32`` in [0, 1] (grey 0.5 when the file had none).
        labels: ``(n,) int64`` NYU40 ids, 0 = unlabelled.
        has_colors: False when the file carried no vertex colours.
        source: where the scene came from (a path, or a short description).
        warnings: human-readable warnings produced while loading.

    The constructor converts dtypes and validates shapes, finiteness, colour range, label range
    (0..40) and face indices, raising :class:`SceneError`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    has_colors: bool = True
    source: str = ""
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        where = _where(self.source)
        v = np.ascontiguousarray(np.asarray(self.vertices, dtype=np.float64))
        if v.ndim != 2 or v.shape[1] != 3:
            raise SceneError(f"{where}vertices must have shape (n, 3), got {v.shape}")
        n = v.shape[0]
        if n == 0:
            raise SceneError(f"{where}the mesh is empty (0 vertices)")
        finite = np.isfinite(v).all(axis=1)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            many = "1 vertex has" if bad.size == 1 else f"{bad.size} vertices have"
            raise SceneError(
                f"{where}{many} NaN or infinite coordinates "
                f"(first: vertex {bad[0]} = {v[bad[0]].tolist()})"
            )
        f = np.asarray(self.faces)
        if f.ndim != 2 or f.shape[1] != 3:
            raise SceneError(f"{where}faces must have shape (m, 3), got {f.shape}")
        if f.shape[0] == 0:
            raise SceneError(f"{where}the mesh has {n} vertices but no faces")
        if f.dtype.kind not in "iu":
            if f.dtype.kind == "f" and np.all(np.mod(f, 1) == 0):
                f = f.astype(np.int64)
            else:
                raise SceneError(f"{where}face indices must be integers, got dtype {f.dtype}")
        f = np.ascontiguousarray(f, dtype=np.int64)
        lo, hi = int(f.min()), int(f.max())
        if lo < 0 or hi >= n:
            bad = lo if lo < 0 else hi
            face = int(np.flatnonzero((f == bad).any(axis=1))[0])
            raise SceneError(
                f"{where}face {face} uses vertex index {bad}, but the mesh has {n} vertices "
                f"(valid indices 0-{n - 1})"
            )
        c = np.asarray(self.colors, dtype=np.float32)
        if c.shape != (n, 3):
            raise SceneError(f"{where}colors must have shape ({n}, 3), got {c.shape}")
        if not np.isfinite(c).all():
            raise SceneError(f"{where}vertex colours contain NaN or infinite values")
        if c.size and (c.min() < -1e-4 or c.max() > 1 + 1e-4):
            raise SceneError(
                f"{where}vertex colours must lie in [0, 1], got range "
                f"[{float(c.min()):.4g}, {float(c.max()):.4g}]"
            )
        c = np.ascontiguousarray(np.clip(c, 0.0, 1.0))
        lab = np.asarray(self.labels)
        if lab.ndim == 2 and lab.shape[1] == 1:
            lab = lab[:, 0]
        if lab.ndim != 1 or lab.shape[0] != n:
            raise SceneError(
                f"{where}there are {lab.size} labels but the mesh has {n} vertices"
                if lab.ndim == 1
                else f"{where}labels must have shape ({n},), got {lab.shape}"
            )
        if lab.dtype.kind not in "iu":
            if lab.dtype.kind == "f" and np.isfinite(lab).all() and np.all(np.mod(lab, 1) == 0):
                pass
            else:
                raise SceneError(f"{where}labels must be integers, got dtype {lab.dtype}")
        lab = np.ascontiguousarray(lab, dtype=np.int64)
        _check_label_range(lab, self.source)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "colors", c)
        object.__setattr__(self, "labels", lab)
        object.__setattr__(self, "has_colors", bool(self.has_colors))
        object.__setattr__(self, "source", str(self.source))
        object.__setattr__(self, "warnings", tuple(str(w) for w in self.warnings))

    def __repr__(self) -> str:
        return (
            f"Scene(n_vertices={self.n_vertices}, n_faces={self.n_faces}, "
            f"categories={self.categories()}, has_colors={self.has_colors}, "
            f"source={self.source!r}, warnings={len(self.warnings)})"
        )

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def categories(self) -> dict[int, int]:
        """``{NYU40 id: vertex count}`` for every id present except 0, sorted by id."""
        ids, counts = np.unique(self.labels, return_counts=True)
        return {int(i): int(c) for i, c in zip(ids, counts) if i != 0}

    def describe_categories(self) -> str:
        """One line such as ``"wall (1): 1200 vertices, floor (2): 800 vertices"``."""
        cats = self.categories()
        if not cats:
            return "no labelled vertices (every label is 0)"
        return ", ".join(f"{NYU40[i].name} ({i}): {n} vertices" for i, n in cats.items())

    def with_colors(self, colors: np.ndarray) -> "Scene":
        """A copy with ``colors`` ``(n, 3)`` in [0, 1] (``has_colors`` becomes True)."""
        return dataclasses.replace(self, colors=colors, has_colors=True)


def _check_label_range(labels: np.ndarray, source: str = "") -> None:
    if labels.size == 0:
        return
    lo, hi = int(labels.min()), int(labels.max())
    if lo < 0 or hi > _MAX_LABEL:
        bad = lo if lo < 0 else hi
        count = int(np.count_nonzero((labels < 0) | (labels > _MAX_LABEL)))
        raise SceneError(
            f"{_where(source)}label {bad} is outside the NYU40 ids 0-{_MAX_LABEL} "
            f"({count} vertices have such labels)"
        )


# --------------------------------------------------------------------------------------------
# public loader


def load_scene(path: str | os.PathLike, labels: str | os.PathLike | None = None) -> Scene:
    """Load a labelled mesh from any layout of docs/method.md.

    Args:
        path: a ``.ply`` or ``.obj`` mesh (or a directory holding exactly one ScanNet
            ``*_vh_clean_2.ply`` or one mesh file).
        labels: optional label source: a ``.labels.ply`` (its ``label`` property, and its faces
            when ``path`` has none), a ``.txt`` with one integer per vertex, a ``.npy`` integer
            array ``(n,)``, or a SceneNN ``.xml`` annotation.

    Returns:
        a validated :class:`Scene`.

    Raises:
        SceneError: missing file, not a mesh, truncated/corrupt PLY, no faces, label count !=
            vertex count, labels outside 0..40, NaN/inf coordinates, face index out of range,
            empty mesh.
    """
    p = Path(path)
    if not p.exists():
        raise SceneError(f"scene file not found: {p}")
    if p.is_dir():
        p = _pick_in_directory(p)
    if not p.is_file():
        raise SceneError(f"{p} is not a regular file")
    label_path = Path(labels) if labels is not None else None
    if label_path is not None:
        if not label_path.exists():
            raise SceneError(f"label file not found: {label_path}")
        if not label_path.is_file():
            raise SceneError(f"label file {label_path} is not a regular file")
    kind = _sniff_mesh(p)
    if kind == "ply":
        return _load_ply_scene(p, label_path)
    return _load_obj_scene(p, label_path)


def load_labels(path: str | os.PathLike, n_vertices: int) -> np.ndarray:
    """Read per-vertex labels ``(n_vertices,) int64`` from ``.txt``/``.npy``/``.ply``.

    (SceneNN ``.xml`` needs the mesh's instance ids; use :func:`load_scene` for it.)
    Raises :class:`SceneError` on a missing file, a count mismatch or ids outside 0..40.
    """
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"label file not found: {p}")
    if p.suffix.lower() == ".xml":
        raise SceneError(f"{p} is a SceneNN annotation; load it together with its mesh via load_scene")
    if p.suffix.lower() == ".ply":
        lab, _, n = _read_label_ply(p)
        _check_count(lab, n_vertices, p)
    else:
        lab = _read_label_array(p, n_vertices)
    _check_label_range(lab, str(p))
    return lab


# --------------------------------------------------------------------------------------------
# file type detection


def _pick_in_directory(d: Path) -> Path:
    scannet = sorted(d.glob("*_vh_clean_2.ply"))
    if len(scannet) == 1:
        return scannet[0]
    meshes = sorted(
        q
        for q in d.iterdir()
        if q.suffix.lower() in (".ply", ".obj") and not q.name.lower().endswith(".labels.ply")
    )
    if len(meshes) == 1:
        return meshes[0]
    if not meshes:
        raise SceneError(f"directory {d} holds no .ply or .obj mesh")
    names = ", ".join(q.name for q in meshes[:5])
    raise SceneError(f"directory {d} holds several meshes ({names}); name the mesh file itself")


def _sniff_mesh(p: Path) -> str:
    try:
        with open(p, "rb") as fh:
            head = fh.read(65536)
    except OSError as e:
        raise SceneError(f"cannot read {p}: {e.strerror or e}") from None
    if not head:
        raise SceneError(f"{p} is empty (0 bytes), not a mesh")
    suffix = p.suffix.lower()
    if head[:3] == b"ply" and head[3:4] in (b"\n", b"\r", b" "):
        return "ply"
    if suffix == ".ply":
        raise SceneError(f"{p} is not a PLY file (it does not start with a 'ply' header)")
    if suffix == ".obj" or re.search(rb"(^|\n)\s*v\s", head):
        if b"\x00" in head:
            raise SceneError(f"{p} is not a mesh: binary data, expected a PLY or a text OBJ file")
        return "obj"
    raise SceneError(
        f"{p} is not a mesh: expected a PLY or OBJ file (got {suffix or 'no extension'})"
    )


# --------------------------------------------------------------------------------------------
# PLY


def _read_ply(p: Path):
    """PlyData of ``p``; every plyfile/numpy failure becomes one SceneError sentence."""
    from plyfile import PlyData

    try:
        with open(p, "rb") as fh:
            try:
                ply = PlyData.read(
                    fh,
                    mmap="c",
                    known_list_len={"face": {name: 3 for name in _FACE_PROPERTIES}},
                )
            except Exception as e:  # noqa: BLE001 - polygon faces: retry without the fast path
                if "unexpected list length" not in str(e):
                    raise
                fh.seek(0)
                ply = PlyData.read(fh, mmap=False)
            # materialise every element while the file is open
            for el in ply.elements:
                el.data = np.array(el.data)
    except SceneError:
        raise
    except Exception as e:  # noqa: BLE001 - plyfile raises many exception types
        reason = " ".join(str(e).split()) or type(e).__name__
        if len(reason) > 160:
            reason = reason[:157] + "..."
        raise SceneError(f"{p} is not a readable PLY file (truncated or corrupt: {reason})") from None
    return ply


def _element(ply, name: str):
    for el in ply.elements:
        if el.name == name:
            return el
    return None


def _vertex_data(ply, p: Path) -> np.ndarray:
    el = _element(ply, "vertex")
    if el is None:
        raise SceneError(f"{p} has no 'vertex' element, so it is not a mesh")
    data = el.data
    names = data.dtype.names or ()
    missing = [a for a in ("x", "y", "z") if a not in names]
    if missing:
        raise SceneError(f"{p} has vertices without {'/'.join(missing)} coordinates")
    return data


def _ply_vertices(data: np.ndarray) -> np.ndarray:
    return np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64)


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


def _ply_colours(data: np.ndarray, p: Path) -> np.ndarray | None:
    names = data.dtype.names or ()
    for trio in _COLOUR_PROPERTY_SETS:
        if all(t in names for t in trio):
            return _colour_array([data[t] for t in trio], p)
    return None


def _ply_label_property(data: np.ndarray) -> str | None:
    names = data.dtype.names or ()
    lower = {n.lower(): n for n in names}
    for cand in LABEL_PROPERTIES:
        if cand in names:
            return cand
        if cand.lower() in lower:
            return lower[cand.lower()]
    return None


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


def _ply_faces(ply, p: Path) -> np.ndarray | None:
    el = _element(ply, "face")
    if el is None or el.count == 0:
        return None
    data = el.data
    names = data.dtype.names or ()
    prop = next((n for n in _FACE_PROPERTIES if n in names), None)
    if prop is None:
        raise SceneError(f"{p} has a face element without a 'vertex_indices' list")
    col = data[prop]
    if col.dtype != object and col.ndim == 2:
        return col.astype(np.int64)
    counts = np.fromiter((len(x) for x in col), dtype=np.int64, count=len(col))
    if counts.size and np.all(counts == 3):
        return np.stack(col).astype(np.int64).reshape(-1, 3)
    flat = np.concatenate([np.asarray(x, dtype=np.int64) for x in col]) if len(col) else np.zeros(0, np.int64)
    return _triangulate(flat, counts, p)


def _read_label_ply(p: Path) -> tuple[np.ndarray, np.ndarray | None, int]:
    """``(labels (n,) int64, faces (m,3) int64 or None, n)`` from a ``.labels.ply``."""
    ply = _read_ply(p)
    data = _vertex_data(ply, p)
    prop = _ply_label_property(data)
    if prop is None:
        raise SceneError(
            f"{p} has no per-vertex label property (looked for {', '.join(LABEL_PROPERTIES)})"
        )
    lab = _int_labels(data[prop], p, f"'{prop}' values")
    return lab, _ply_faces(ply, p), len(data)


def _check_count(lab: np.ndarray, n: int, source: Path) -> None:
    if lab.shape[0] != n:
        raise SceneError(f"{source} has {lab.shape[0]} labels but the mesh has {n} vertices")


def _companion_label_plys(p: Path, want_faces: bool) -> list[Path]:
    name = p.name
    stem = name[:-4] if name.lower().endswith(".ply") else p.stem
    if stem.lower().endswith(".labels"):
        return []
    out = []
    first = p.with_name(stem + ".labels.ply")
    if first.is_file():
        out.append(first)
    if want_faces:
        for q in sorted(p.parent.glob("*.labels.ply")):
            if q != first and q != p:
                out.append(q)
    return out


def _assemble(vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray | None,
              labels: np.ndarray, p: Path, warnings: list[str]) -> Scene:
    """The Scene of a loaded file; no colours means grey 0.5 and a warning."""
    has_colors = colours is not None
    if colours is None:
        colours = np.full((len(vertices), 3), 0.5, dtype=np.float32)
        warnings.append(NO_COLOUR_WARNING)
    return Scene(vertices=vertices, faces=faces, colors=colours, labels=labels,
                 has_colors=has_colors, source=str(p), warnings=tuple(warnings))


def _load_ply_scene(p: Path, label_path: Path | None) -> Scene:
    warnings: list[str] = []
    ply = _read_ply(p)
    data = _vertex_data(ply, p)
    n = len(data)
    if n == 0:
        raise SceneError(f"{p}: the mesh is empty (0 vertices)")
    vertices = _ply_vertices(data)
    colours = _ply_colours(data, p)
    faces = _ply_faces(ply, p)
    own_prop = _ply_label_property(data)
    labels: np.ndarray | None = None
    label_source = ""

    # SceneNN: an explicit or sibling .xml maps the instance ids (or colours) to nyu_class.
    xml_path = None
    if label_path is not None and label_path.suffix.lower() == ".xml":
        xml_path = label_path
    elif label_path is None:
        sibling = p.with_suffix(".xml")
        if sibling.is_file():
            xml_path = sibling
    if xml_path is not None:
        instance = data[own_prop] if own_prop is not None else None
        labels, more = _scenenn_labels(xml_path, instance, colours, n, p)
        warnings.extend(more)
        label_source = str(xml_path)
    elif label_path is not None:
        if label_path.suffix.lower() == ".ply":
            lab, lab_faces, lab_n = _read_label_ply(label_path)
            if lab_n != n:
                raise SceneError(
                    f"{label_path} has {lab_n} vertices but the mesh {p.name} has {n}; "
                    "they must be the same vertices in the same order"
                )
            labels = lab
            if faces is None:
                faces = lab_faces
        else:
            labels = _read_label_array(label_path, n)
        label_source = str(label_path)
    else:
        if own_prop is not None:
            labels = _int_labels(data[own_prop], p, f"'{own_prop}' values")
            label_source = f"{p} ('{own_prop}')"
    if xml_path is None and (faces is None or labels is None):
        # ScanNet pair / authors' layout: the .labels.ply beside the mesh supplies labels and,
        # for a vertex-only PLY, the faces.
        same_stem = p.with_name(p.name[:-4] + ".labels.ply") if p.name.lower().endswith(".ply") else None
        for q in _companion_label_plys(p, want_faces=faces is None):
            if label_path is not None and q == label_path:
                continue
            lab, lab_faces, lab_n = _read_label_ply(q)
            if lab_n != n:
                if q == same_stem:
                    raise SceneError(
                        f"{q} has {lab_n} vertices but the mesh {p.name} has {n}; "
                        "they must be the same vertices in the same order"
                    )
                continue
            if labels is None:
                labels = lab
                label_source = str(q)
            if faces is None:
                faces = lab_faces
            break

    if faces is None:
        raise SceneError(
            f"{p} has {n} vertices but no faces (a point cloud, not a mesh); pass the mesh that "
            "supplies the faces, e.g. the matching .labels.ply, as labels"
        )
    if p.name.lower().endswith(".labels.ply"):
        warnings.append(
            f"{p.name} is a ScanNet label mesh: its colours are the label palette, not photo "
            "colours; load the _vh_clean_2.ply beside it to style the real colours"
        )
    if labels is None:
        labels = np.zeros(n, dtype=np.int64)
        warnings.append(
            f"no semantic labels found for {p.name} (no label property, .labels.ply, label file "
            "or SceneNN .xml); every vertex is unlabelled (0)"
        )
    else:
        _check_label_range(labels, label_source or str(p))
    return _assemble(vertices, faces, colours, labels, p, warnings)


# --------------------------------------------------------------------------------------------
# label files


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
                vals.append(int(x))
            lab = np.array(vals, dtype=np.int64)
    _check_count(lab, n, p)
    return lab


def _parse_colour(text: str | None) -> tuple[int, int, int] | None:
    if not text:
        return None
    t = text.strip()
    if t.startswith("#") and len(t) == 7:
        try:
            return tuple(int(t[i : i + 2], 16) for i in (1, 3, 5))  # type: ignore[return-value]
        except ValueError:
            return None
    parts = [x for x in re.split(r"[\s,;]+", t) if x]
    if len(parts) < 3:
        return None
    try:
        vals = [float(x) for x in parts[:3]]
    except ValueError:
        return None
    if all(v <= 1.0 for v in vals) and any(v % 1 for v in vals):
        vals = [v * 255.0 for v in vals]
    return tuple(int(round(v)) for v in vals)  # type: ignore[return-value]


def _scenenn_labels(
    xml_path: Path,
    instance: np.ndarray | None,
    colours: np.ndarray | None,
    n: int,
    mesh_path: Path,
) -> tuple[np.ndarray, list[str]]:
    """NYU40 labels ``(n,) int64`` from a SceneNN annotation.

    The XML holds ``<label id="3" color="r g b" nyu_class="chair" .../>`` elements. Instance ids
    (the PLY's ``label`` property) are matched to ``id``; without instance ids, vertex colours
    are matched to ``color``.
    """
    try:
        root = ET.parse(xml_path).getroot()
    except ET.ParseError as e:
        raise SceneError(f"{xml_path} is not a readable SceneNN XML annotation ({e})") from None
    except OSError as e:
        raise SceneError(f"cannot read {xml_path}: {e.strerror or e}") from None
    entries = list(root.iter("label"))
    if not entries:
        raise SceneError(f"{xml_path} has no <label> elements, so it is not a SceneNN annotation")
    warnings: list[str] = []
    unknown: dict[str, int] = {}
    by_id: dict[int, int] = {}
    by_colour: dict[int, int] = {}
    for el in entries:
        cls = el.get("nyu_class")
        if cls is None:
            cls = el.get("nyu40class", el.get("text", ""))
        try:
            cid = nyu_class_to_id(cls)
        except ValueError:
            unknown[cls] = unknown.get(cls, 0) + 1
            cid = 0
        ident = el.get("id")
        if ident is not None:
            try:
                by_id[int(ident)] = cid
            except ValueError:
                raise SceneError(f"{xml_path}: label id must be an integer, got {ident!r}") from None
        rgb = _parse_colour(el.get("color"))
        if rgb is not None:
            by_colour[(rgb[0] << 16) | (rgb[1] << 8) | rgb[2]] = cid
    if unknown:
        names = ", ".join(f"'{k}'" for k in sorted(unknown))
        warnings.append(f"{xml_path.name}: nyu_class {names} is not a NYU40 category; those vertices are unlabelled (0)")
    if instance is not None:
        inst = _int_labels(np.asarray(instance), mesh_path, "instance ids")
        keys, inverse = np.unique(inst, return_inverse=True)
        mapped = np.array([by_id.get(int(k), 0) for k in keys], dtype=np.int64)
        missing = [int(k) for k in keys if int(k) not in by_id and int(k) != 0]
        if missing:
            warnings.append(
                f"{xml_path.name} does not annotate instance ids {missing[:10]}; "
                "their vertices are unlabelled (0)"
            )
        return mapped[inverse.reshape(-1)], warnings
    if colours is None:
        raise SceneError(
            f"{mesh_path} has neither instance ids (a 'label' property) nor colours to match "
            f"against {xml_path.name}"
        )
    rgb = np.round(colours.astype(np.float64) * 255.0).astype(np.int64)
    packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    keys, inverse = np.unique(packed, return_inverse=True)
    mapped = np.array([by_colour.get(int(k), 0) for k in keys], dtype=np.int64)
    warnings.append(
        f"{mesh_path.name} has no instance ids; labels come from matching its vertex colours to "
        f"{xml_path.name}, so its colours are instance colours, not photo colours"
    )
    return mapped[inverse.reshape(-1)], warnings


# --------------------------------------------------------------------------------------------
# OBJ


def _parse_obj(
    p: Path, warnings: list[str] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(vertices (n,3) float64, faces (m,3) int64 0-based, colors (n,3) float32 or None)``.

    Vertex lines may be ``v x y z``, ``v x y z w`` or ``v x y z r g b``; faces may use
    ``a/b/c`` syntax, negative (relative) indices and polygons (fan-triangulated).
    """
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
    try:
        vals = np.array(" ".join(vlines).split(), dtype=np.float64)
    except ValueError:
        bad = next(i for i, s in enumerate(vlines) if not _all_floats(s))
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
    try:
        flat = np.array(joined.split(), dtype=np.int64)
    except ValueError:
        bad = next(i for i, s in enumerate(frows) if not _all_ints(s))
        raise SceneError(f"{p}: face {bad + 1} has a non-integer index: 'f {flines[bad][:60]}'") from None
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


def _all_floats(s: str) -> bool:
    try:
        [float(x) for x in s.split()]
    except ValueError:
        return False
    return True


def _all_ints(s: str) -> bool:
    try:
        [int(x) for x in s.split()]
    except ValueError:
        return False
    return True


_OBJ_LABEL_SUFFIXES = (".labels.txt", ".labels.npy", "_labels.txt", "_labels.npy", ".txt", ".npy")


def _load_obj_scene(p: Path, label_path: Path | None) -> Scene:
    warnings: list[str] = []
    vertices, faces, colours = _parse_obj(p, warnings)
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


# --------------------------------------------------------------------------------------------
# OBJ writer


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
