"""Labels for an unlabelled room: structure from geometry, objects from text-prompted segmentation.

:func:`label_scene` runs both steps (:mod:`lasst.labeling.structure`,
:mod:`lasst.labeling.objects`); :func:`write_label_file` writes the result in the label-file
format ``lasst stylize --labels`` reads (one integer per vertex per line) with a JSON sidecar
``<labels file>.json`` that records how the labels were made (:data:`SIDECAR_FORMAT`).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lasst.atomic import atomic_open
from lasst.scene.labelfiles import SIDECAR_FORMAT, read_label_sidecar, sidecar_path



@dataclass(frozen=True)
class LabelResult:
    """``labels (n,) int64`` NYU40 ids and ``provenance`` (the sidecar's JSON object)."""

    labels: np.ndarray
    provenance: dict


def _file_digest(path: str) -> str | None:
    p = Path(path)
    if not p.is_file():
        return None
    h = hashlib.sha256()
    with open(p, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def label_scene(scene, find: list[str] | None = None, segmenter=None, *, views: int = 24,
                min_confidence: float = 0.5, up: str | None = None, seed: int = 0,
                load_options: dict | None = None) -> LabelResult:
    """Structure (always) and the ``find`` categories (with ``segmenter``) of ``scene``.

    ``find`` is resolved before any rendering, so a term that maps to nothing fails first.
    ``load_options`` (``up``, ``densify`` given to :func:`lasst.scene.load_scene`) are recorded
    so a later run can load the scene the same way.
    """
    from lasst import __version__
    from lasst.labeling.structure import label_structure

    targets = []
    if find:
        # Only finding objects needs torch: the job service labels structure in its API process.
        from lasst.labeling.objects import label_objects, resolve_find_terms

        targets = resolve_find_terms(find)
    if targets and segmenter is None:
        raise ValueError("finding objects needs a segmentation model")
    structure = label_structure(scene, up=up, seed=seed)
    labels = structure.labels.copy()
    provenance = {
        "format": SIDECAR_FORMAT,
        "predicted": True,
        "lasst_version": __version__,
        "scene": {"source": scene.source, "vertices": scene.n_vertices,
                  "sha256": _file_digest(scene.source), "load_options": load_options or {}},
        "structure": {"method": "RANSAC planes (Open3D segment_plane) with a bounding-plane "
                                "test; floor 2, wall 1, ceiling 22", **structure.summary()},
        "objects": None,
    }
    if targets:
        objects = label_objects(scene, targets, segmenter, structure.labels, views=views,
                                min_confidence=min_confidence, seed=seed)
        labels = np.where(objects.labels > 0, objects.labels, labels)
        provenance["objects"] = objects.summary(segmenter.name, min_confidence)
    ids, counts = np.unique(labels, return_counts=True)
    provenance["counts"] = {str(int(i)): int(c) for i, c in zip(ids, counts)}
    return LabelResult(labels=labels.astype(np.int64), provenance=provenance)


def write_label_file(path: str | os.PathLike, result: LabelResult) -> tuple[Path, Path]:
    """Write ``path`` (one integer per line) and its sidecar, each all or nothing."""
    import json

    dest = Path(path)
    side = sidecar_path(dest)
    text = "\n".join(str(int(x)) for x in result.labels) + "\n"
    with atomic_open(dest, "w", encoding="ascii", newline="\n") as lab, \
            atomic_open(side, "w", encoding="utf-8") as meta:
        lab.write(text)
        json.dump({**result.provenance, "labels_file": dest.name}, meta, indent=2)
    return dest, side


read_sidecar = read_label_sidecar
