"""The scenes room's service: validate an uploaded room with lasst and store it.

An upload arrives as files staged on the local disk (``server.scenes.uploads``); ``create_scene``
reads them exactly as ``lasst stylize`` does, stores them under ``scenes/<id>/`` and inserts the
row, or leaves nothing behind.
"""
from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Iterable

from sqlalchemy.orm import Session

from server.core.db import utcnow
from server.core.errors import Invalid, TooLarge
from server.core.models import Scene
from server.core.rows import get_scene, page
from server.core.scene_files import category_counts, load_scene_files
from server.core.schemas import SceneStored
from server.core.storage import Storage
from server.scenes.schemas import SceneCreate
from server.scenes.uploads import StagedFile

__all__ = ["create_scene", "get_scene", "list_scenes"]

MESH_SUFFIXES = (".ply", ".obj")
LABEL_SUFFIXES = (".labels.ply", ".ply", ".txt", ".npy", ".xml")
PREDICTED_SUFFIXES = (".txt", ".npy")


def _suffix_from_name(filename: str | None, allowed: Iterable[str]) -> str | None:
    name = (filename or "").lower()
    for suffix in sorted(allowed, key=len, reverse=True):
        if name.endswith(suffix):
            return suffix
    return None


def _mesh_suffix(filename: str | None, head: bytes) -> str:
    suffix = _suffix_from_name(filename, MESH_SUFFIXES)
    if suffix:
        return suffix
    return ".ply" if head.startswith(b"ply") else ".obj"


def _labels_suffix(filename: str | None, head: bytes) -> str:
    suffix = _suffix_from_name(filename, LABEL_SUFFIXES)
    if suffix == ".ply":
        return ".labels.ply"
    if suffix:
        return suffix
    if head.startswith(b"ply"):
        return ".labels.ply"
    if head.startswith(b"\x93NUMPY"):
        return ".npy"
    if head.lstrip().startswith(b"<"):
        return ".xml"
    return ".txt"


def _predicted_suffix(filename: str | None, head: bytes) -> str:
    suffix = _suffix_from_name(filename, PREDICTED_SUFFIXES)
    if suffix:
        return suffix
    return ".npy" if head.startswith(b"\x93NUMPY") else ".txt"


def _client_message(message: str, replacements: dict[str, str]) -> str:
    for internal, shown in sorted(replacements.items(), key=lambda kv: -len(kv[0])):
        message = message.replace(internal, shown)
    return message


def create_scene(
    session: Session,
    storage: Storage,
    meta: SceneCreate,
    staging_dir: Path,
    mesh: StagedFile,
    labels: StagedFile | None = None,
    predicted: StagedFile | None = None,
) -> SceneStored:
    """Validate the staged files, move them under ``scenes/<id>/`` and insert the row.

    On any error nothing is left behind: no row, no file (the caller removes ``staging_dir``).
    """
    from lasst.scene import SceneError

    scene_id = str(uuid.uuid4())
    replacements: dict[str, str] = {str(staging_dir) + os.sep: "", str(staging_dir): ""}
    mesh_path = staging_dir / ("mesh" + _mesh_suffix(mesh.filename, mesh.head))
    os.replace(mesh.path, mesh_path)
    replacements[str(mesh_path)] = mesh.filename or "the mesh"
    labels_path = predicted_path = None
    if labels is not None:
        labels_path = staging_dir / ("mesh" + _labels_suffix(labels.filename, labels.head))
        os.replace(labels.path, labels_path)
        replacements[str(labels_path)] = labels.filename or "the labels file"
    if predicted is not None:
        predicted_path = staging_dir / ("predicted_labels" + _predicted_suffix(predicted.filename, predicted.head))
        os.replace(predicted.path, predicted_path)
        replacements[str(predicted_path)] = predicted.filename or "the predicted labels file"

    try:
        scene, predicted_labels = load_scene_files(mesh_path, labels_path, predicted_path)
    except (SceneError, ValueError) as exc:
        raise Invalid(_client_message(str(exc), replacements)) from None
    except MemoryError:
        raise TooLarge("the scene is too large to load") from None

    counts = scene.categories()
    predicted_counts = None
    if predicted_labels is not None:
        import numpy as np

        ids, n = np.unique(predicted_labels, return_counts=True)
        predicted_counts = category_counts({int(i): int(c) for i, c in zip(ids, n)})
    warnings = [_client_message(w, replacements) for w in scene.warnings]

    rel = lambda p: storage.scene_file_ref(scene_id, p.name) if p is not None else None  # noqa: E731
    row = Scene(
        id=scene_id,
        dataset=meta.dataset,
        name=meta.name or (mesh.filename or "")[:255],
        mesh_path=rel(mesh_path),
        labels_path=rel(labels_path),
        predicted_labels_path=rel(predicted_path),
        num_vertices=int(scene.n_vertices),
        num_faces=int(scene.n_faces),
        has_colors=bool(scene.has_colors),
        categories=category_counts(counts),
        predicted_categories=predicted_counts,
        warnings=warnings,
        created_at=utcnow(),
    )
    # Keep only the files the row names, then store the directory (a rename on the local
    # backend, streamed uploads to an object store) and commit.
    keep = {p for p in (mesh_path, labels_path, predicted_path) if p is not None}
    for p in staging_dir.iterdir():
        if p not in keep:
            p.unlink(missing_ok=True)
    prefix = storage.scene_prefix(scene_id)
    try:
        storage.put_dir(prefix, staging_dir)
        session.add(row)
        session.commit()
    except BaseException:
        session.rollback()
        storage.delete(prefix)
        raise
    return SceneStored.model_validate(row)


def list_scenes(session: Session, limit: int, offset: int, dataset: str | None = None):
    return page(session, Scene, SceneStored, limit, offset, dataset=dataset)
