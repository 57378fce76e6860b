"""Reading a stored scene's files with lasst, exactly as ``lasst stylize`` reads them.

Shared by the scenes domain (validating an upload) and the worker (loading a job's scene).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from server.core.errors import Gone, Invalid
from server.core.schemas import SceneStored
from server.core.storage import Storage


def load_scene_files(mesh: Path, labels: Path | None, predicted: Path | None):
    """Returns (scene, predicted labels or None); lasst's ``SceneError``/``ValueError`` on bad files.

    The files are read under the service's decoded-size budget (``Settings.scene_budget``:
    texels, vertices after instancing, files the mesh names), checked before decoding."""
    from lasst.scene import load_labels, load_scene
    from server.core.settings import get_settings

    scene = load_scene(mesh, labels=labels, budget=get_settings().scene_budget)
    predicted_labels = None
    if predicted is not None:
        predicted_labels = load_labels(predicted, scene.n_vertices)
    return scene, predicted_labels


def category_counts(counts: dict[int, int]) -> list[dict[str, Any]]:
    """``[{"id", "name", "vertices"}]`` of every labelled category, as scene rows store them."""
    from lasst.categories import category_name

    return [
        {"id": int(cid), "name": category_name(int(cid)), "vertices": int(n)}
        for cid, n in sorted(counts.items())
        if int(cid) != 0
    ]


def _sidecar_beside(storage: Storage, labels_key: str, labels: Path) -> None:
    """Put the stored sidecar of predicted labels (``lasst label``'s provenance, which
    ``load_scene`` reads beside the label file) next to a local copy of the label file.

    With the local backend the copy is the stored file itself and its sidecar is already there.
    """
    from lasst.scene.labelfiles import sidecar_path

    local = sidecar_path(labels)
    if local.exists():
        return
    try:
        with storage.open(sidecar_path(labels_key).as_posix()) as src:
            data = src.read()
    except FileNotFoundError:
        return
    local.write_bytes(data)


PREDICTED_MISSING = "mask 'predicted' needs a scene uploaded with predicted labels"

#: Beside a scene's mesh, the list of the files it names that came with it (``{"files":
#: [names relative to the mesh's folder]}``): what a copy of the mesh needs beside it.
SIDE_FILES_MANIFEST = "side_files.json"


def _side_files_beside(storage: Storage, mesh_key: str, mesh: Path) -> None:
    """Put the stored files the mesh names (its material, textures) next to a local copy of the
    mesh; with the local backend the copy is the stored file and they are already there."""
    import json

    folder = mesh_key.rsplit("/", 1)[0]
    try:
        with storage.open(f"{folder}/{SIDE_FILES_MANIFEST}") as fh:
            names = json.load(fh).get("files", [])
    except FileNotFoundError:
        return
    for name in names:
        local = mesh.parent / name
        if local.exists():
            continue
        local.parent.mkdir(parents=True, exist_ok=True)
        try:
            with storage.open(f"{folder}/{name}") as src, open(local, "wb") as dst:
                while chunk := src.read(1 << 20):
                    dst.write(chunk)
        except FileNotFoundError:
            raise Gone(f"the file {name!r} of a scene is missing from storage") from None


@contextmanager
def scene_file_copies(storage: Storage, scene_row: SceneStored, mask: str
                      ) -> Iterator[tuple[Path, Path | None, Path | None]]:
    """(mesh, labels, predicted labels or None) of a stored scene as local paths (the files
    themselves with the local backend), removed on exit; ``Gone`` when they are missing."""
    if mask == "predicted" and not scene_row.predicted_labels_path:
        raise Invalid(PREDICTED_MISSING)
    with ExitStack() as stack:
        def local(key: str | None) -> Path | None:
            if not key:
                return None
            try:
                return stack.enter_context(storage.local_copy(key))
            except FileNotFoundError:
                raise Gone(f"the files of scene {scene_row.id!r} are missing from storage") from None

        mesh = local(scene_row.mesh_path)
        _side_files_beside(storage, scene_row.mesh_path, mesh)
        labels = local(scene_row.labels_path)
        if labels is not None:
            _sidecar_beside(storage, scene_row.labels_path, labels)
        predicted = local(scene_row.predicted_labels_path) if mask == "predicted" else None
        yield mesh, labels, predicted


def load_scene_for_job(storage: Storage, scene_row: SceneStored, mask: str):
    """The ``lasst.scene.Scene`` a job runs on: ground-truth labels, or the predicted ones."""
    with scene_file_copies(storage, scene_row, mask) as (mesh, labels, predicted):
        scene, predicted_labels = load_scene_files(mesh, labels, predicted)
    if predicted_labels is not None:
        scene = dataclasses.replace(scene, labels=predicted_labels)
    return scene
