"""Labels for an unlabelled room: structure from geometry, objects from text-prompted segmentation.

:func:`label_scene` runs both steps (:mod:`lasst.labeling.structure`,
:mod:`lasst.labeling.objects`); :func:`write_label_file` writes the result in the label-file
format ``lasst stylize --labels`` reads (one integer per vertex per line) with a JSON sidecar
``<labels file>.json`` that records how the labels were made (:data:`SIDECAR_FORMAT`), and a
confidence file ``<labels file>.confidence.txt``: one number in [0, 1] per vertex per line, how
sure its label is (the sidecar names it as ``confidence_file``). Structure vertices carry the
confidence of :func:`lasst.labeling.structure.label_structure`, found objects the fused score of
their prompt, the unlabelled rest how sure the labeller is that they are none of those.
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
    """``labels (n,) int64`` NYU40 ids, ``confidence (n,)`` in [0, 1] and ``provenance`` (the
    sidecar's JSON object)."""

    labels: np.ndarray
    provenance: dict
    confidence: np.ndarray | None = None


#: Default thresholds when none is given: a found object's fused score must reach one half; a
#: structure label is kept whatever its confidence (the geometry found it; its confidence shows
#: where it was unsure).
OBJECT_MIN_CONFIDENCE = 0.5
STRUCTURE_MIN_CONFIDENCE = 0.0


def confidence_path(labels_path: str | os.PathLike) -> Path:
    """Where the per-vertex confidence of a label file lives: ``labels.txt`` ->
    ``labels.txt.confidence.txt``."""
    p = Path(labels_path)
    return p.with_name(p.name + ".confidence.txt")


def read_confidence(labels_path: str | os.PathLike, n_vertices: int | None = None
                    ) -> np.ndarray | None:
    """The per-vertex confidence written beside a label file (None when there is none)."""
    p = confidence_path(labels_path)
    if not p.is_file():
        return None
    return load_confidence(p, n_vertices)


def load_confidence(p: str | os.PathLike, n_vertices: int | None = None) -> np.ndarray:
    """A confidence file (one number in [0, 1] per line); ``ValueError`` for anything else."""
    p = Path(p)
    try:
        conf = np.loadtxt(p, dtype=np.float64, ndmin=1)
    except ValueError as exc:
        raise ValueError(f"{p} is not a confidence file (one number per line): {exc}") from None
    if n_vertices is not None and len(conf) != n_vertices:
        raise ValueError(f"{p} holds {len(conf)} confidences for {n_vertices} vertices")
    if len(conf) and (not np.isfinite(conf).all() or conf.min() < 0 or conf.max() > 1):
        raise ValueError(f"{p}: confidences must lie in [0, 1]")
    return conf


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
                min_confidence: float | None = None, up: str | None = None, seed: int = 0,
                load_options: dict | None = None) -> LabelResult:
    """Structure (always) and the ``find`` categories (with ``segmenter``) of ``scene``.

    ``min_confidence``: below it a vertex stays unlabelled, structure and objects alike; None
    takes :data:`OBJECT_MIN_CONFIDENCE` for objects and :data:`STRUCTURE_MIN_CONFIDENCE` for
    structure.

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
    if min_confidence is not None and not 0.0 <= min_confidence <= 1.0:
        raise ValueError(f"min_confidence must lie in [0, 1], got {min_confidence}")
    object_min = OBJECT_MIN_CONFIDENCE if min_confidence is None else min_confidence
    structure_min = STRUCTURE_MIN_CONFIDENCE if min_confidence is None else min_confidence
    structure = label_structure(scene, up=up, seed=seed)
    unsure = (structure.labels > 0) & (structure.confidence < structure_min)
    labels = np.where(unsure, 0, structure.labels)
    # an unlabelled vertex is only as sure of being none of the structure as its label was
    confidence = np.where(unsure, 1.0 - structure.confidence, structure.confidence)
    provenance = {
        "format": SIDECAR_FORMAT,
        "predicted": True,
        "lasst_version": __version__,
        "scene": {"source": scene.source, "vertices": scene.n_vertices,
                  "sha256": _file_digest(scene.source), "load_options": load_options or {}},
        "structure": {"method": "RANSAC plane seeds grown over smooth connected surfaces with "
                                "tolerances measured on the scan, walls bounding the floor's "
                                "footprint, floor vertices by local floor height; floor 2, "
                                "wall 1, ceiling 22",
                      "min_confidence": structure_min,
                      "unsure_vertices": int(unsure.sum()), **structure.summary()},
        "objects": None,
    }
    if targets:
        objects = label_objects(scene, targets, segmenter, labels, views=views,
                                min_confidence=object_min, seed=seed)
        found = objects.labels > 0
        labels = np.where(found, objects.labels, labels)
        confidence = np.where(found, objects.confidence, confidence)
        provenance["objects"] = objects.summary(segmenter.name, object_min)
    ids, counts = np.unique(labels, return_counts=True)
    provenance["counts"] = {str(int(i)): int(c) for i, c in zip(ids, counts)}
    return LabelResult(labels=labels.astype(np.int64), provenance=provenance,
                       confidence=np.clip(confidence, 0.0, 1.0))


def write_label_file(path: str | os.PathLike, result: LabelResult) -> tuple[Path, Path]:
    """Write ``path`` (one integer per line), its sidecar and (when the result has one) its
    confidence file (one number per line), each all or nothing."""
    import contextlib
    import json

    dest = Path(path)
    side = sidecar_path(dest)
    text = "\n".join(str(int(x)) for x in result.labels) + "\n"
    extra = {"labels_file": dest.name}
    conf_text = None
    if result.confidence is not None:
        conf_text = "\n".join(f"{x:.3f}" for x in result.confidence) + "\n"
        extra["confidence_file"] = confidence_path(dest).name
    with contextlib.ExitStack() as stack:
        lab = stack.enter_context(atomic_open(dest, "w", encoding="ascii", newline="\n"))
        meta = stack.enter_context(atomic_open(side, "w", encoding="utf-8"))
        if conf_text is not None:
            conf = stack.enter_context(atomic_open(confidence_path(dest), "w", encoding="ascii",
                                                   newline="\n"))
            conf.write(conf_text)
        lab.write(text)
        json.dump({**result.provenance, **extra}, meta, indent=2)
    return dest, side


read_sidecar = read_label_sidecar
