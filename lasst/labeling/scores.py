"""How predicted structure labels compare with true ones: IoU, precision and recall per class,
and the true labels of a ScanNet scan (its ``_vh_clean_2.labels.ply``) or a 3RScan scan (the
``NYU40`` property of its ``labels.instances.annotated.v2.ply``).

Both are scored on NYU40 ids alike: floor 2, wall 1, ceiling 22 and nothing else (a shower tray,
NYU40 38 ``otherstructure``, a curtain 16 and a door 8 are not structure)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: The structure classes, by NYU40 id.
STRUCTURE_CLASSES = {"floor": 2, "wall": 1, "ceiling": 22}


def class_scores(pred: np.ndarray, truth: np.ndarray,
                 weights: np.ndarray | None = None) -> dict[str, dict]:
    """Per structure class ``{iou, precision, recall, predicted, true}``; a score whose
    denominator is empty (no such vertex predicted, or none true) is None.

    Each vertex counts once, or by its ``weights`` (:func:`vertex_areas`: a finely tessellated
    patch then counts no more than a coarse one of the same area); ``predicted`` and ``true``
    are vertex counts either way."""
    pred, truth = np.asarray(pred), np.asarray(truth)
    if pred.shape != truth.shape:
        raise ValueError(f"predicted and true labels differ in length: {pred.shape} vs "
                         f"{truth.shape}")
    w = np.ones(len(pred)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != pred.shape:
        raise ValueError(f"{len(w)} weights for {len(pred)} vertices")
    out = {}
    for name, k in STRUCTURE_CLASSES.items():
        p, t = pred == k, truth == k
        both, either = float(w[p & t].sum()), float(w[p | t].sum())
        out[name] = {"iou": both / either if either else None,
                     "precision": both / float(w[p].sum()) if p.any() else None,
                     "recall": both / float(w[t].sum()) if t.any() else None,
                     "predicted": int(p.sum()), "true": int(t.sum())}
    return out


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per vertex a third of the area of its faces: the surface each vertex stands for."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    out = np.zeros(len(vertices))
    for j in range(3):
        np.add.at(out, np.asarray(faces)[:, j], area / 3.0)
    return out


def scannet_truth(mesh: str | Path) -> np.ndarray | None:
    """The NYU40 labels of a ScanNet mesh, read from the ``.labels.ply`` beside it (None when
    there is none)."""
    from plyfile import PlyData

    mesh = Path(mesh)
    labels = mesh.with_name(mesh.name[:-len(".ply")] + ".labels.ply") \
        if mesh.name.endswith(".ply") else None
    if labels is None or not labels.is_file():
        return None
    vertex = PlyData.read(str(labels))["vertex"]
    return np.asarray(vertex["label"], dtype=np.int64)


def scannet_mesh(folder: str | Path) -> Path:
    """The ``<scene>_vh_clean_2.ply`` of a ScanNet scan folder."""
    folder = Path(folder)
    mesh = folder / f"{folder.name}_vh_clean_2.ply"
    if not mesh.is_file():
        raise ValueError(f"{folder} holds no {mesh.name} (a ScanNet scan folder has one)")
    return mesh


RSCAN_MESH = "labels.instances.annotated.v2.ply"


def labelled_scan(folder: str | Path) -> tuple[Path, np.ndarray]:
    """``(mesh, true NYU40 labels)`` of a labelled scan folder: ScanNet's
    ``<scene>_vh_clean_2.ply`` with its ``.labels.ply``, or 3RScan's
    ``labels.instances.annotated.v2.ply`` (its ``NYU40`` property)."""
    from plyfile import PlyData

    folder = Path(folder)
    rscan = folder / RSCAN_MESH
    if rscan.is_file():
        vertex = PlyData.read(str(rscan))["vertex"]
        return rscan, np.asarray(vertex["NYU40"], dtype=np.int64)
    mesh = scannet_mesh(folder)
    truth = scannet_truth(mesh)
    if truth is None:
        raise ValueError(f"{folder} holds no labels ({mesh.name} has no .labels.ply beside it)")
    return mesh, truth


def is_labelled_scan(folder: str | Path) -> bool:
    folder = Path(folder)
    return (folder / RSCAN_MESH).is_file() or (
        (folder / f"{folder.name}_vh_clean_2.ply").is_file()
        and (folder / f"{folder.name}_vh_clean_2.labels.ply").is_file())
