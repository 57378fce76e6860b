"""PLY reader: ScanNet pairs, the authors' vertex-only layout, single labelled PLYs, SceneNN meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lasst.scene.arrays import _colour_array, _int_labels, _triangulate
from lasst.scene.container import Scene, SceneError, _assemble, _check_label_range
from lasst.scene.labelfiles import _read_label_array
from lasst.scene.scenenn import _scenenn_labels

#: Vertex properties read as semantic labels, in order of preference: a file carrying NYU40 ids
#: beside instance ids (3RScan's ``NYU40`` beside ``objectId``) gives the NYU40 ids.
LABEL_PROPERTIES = ("label", "semantic", "category_id", "nyu40", "nyu40class", "objectId")
_COLOUR_PROPERTY_SETS = (
    ("red", "green", "blue"),
    ("r", "g", "b"),
    ("diffuse_red", "diffuse_green", "diffuse_blue"),
)
_FACE_PROPERTIES = ("vertex_indices", "vertex_index")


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
