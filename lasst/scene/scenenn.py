"""SceneNN annotations: the ``.xml`` that maps instance ids (or instance colours) to ``nyu_class`` names."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from lasst.categories import nyu_class_to_id
from lasst.scene.arrays import _int_labels
from lasst.scene.container import SceneError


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
