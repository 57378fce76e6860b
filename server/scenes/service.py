"""The scenes domain's service: validate an uploaded scene with lasst and store it.

An upload arrives as files staged on the local disk (``server.scenes.uploads``); ``create_scene``
reads them exactly as ``lasst stylize`` does, stores them under ``scenes/<id>/`` and inserts the
row, or leaves nothing behind.
"""
from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Iterable

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session


from server.core.db import utcnow
from server.core.errors import Conflict, Gone, Invalid, TooLarge
from server.core.models import DATASETS, Scene
from server.core.rows import get_scene, page
from server.core.scene_files import SIDE_FILES_MANIFEST, category_counts
from server.core.settings import get_settings
from server.core.schemas import SceneStored
from server.core.storage import Storage
from server.core.text import MAX_NAME, preview, text_problem
from server.scenes import bundles
from server.scenes.content import content_hash
from server.scenes.reading import UploadFiles, read_upload, unpack_upload
from server.scenes.schemas import SceneCreate
from server.scenes.uploads import StagedFile, StagedUpload

__all__ = ["create_scene", "create_scene_from_upload", "get_scene", "list_scenes",
           "predicted_structure", "scene_mesh_key", "segmenter_problem", "store_scene",
           "store_scene_from_upload"]

#: The parts of a scene upload (``POST /scenes``, and the web app's form with its own extra).
#: ``labels`` is a file, or the value ``auto`` (predict them: ``AUTO_LABELS``).
UPLOAD_FILES = frozenset({"mesh", "labels", "predicted_labels"})
UPLOAD_FIELDS = frozenset({"dataset", "name", "labels"})
#: The upload's field that repeats: the files the mesh names, stored beside it (``bundles``).
SIDE_FILES_FIELD = "files"
UPLOAD_MANY = frozenset({SIDE_FILES_FIELD})
#: The most parts one upload may have: its side files and every other field.
MAX_UPLOAD_PARTS = bundles.MAX_FILES + len(UPLOAD_FILES | UPLOAD_FIELDS) + 8
AUTO_LABELS = "auto"
#: Where predicted labels are stored in a scene's directory (their sidecar beside them).
AUTO_LABELS_FILE = "mesh.txt"
#: The viewer's GLB of a scene, built on first request, in its directory (deleted with it).
VIEWER_MESH_FILE = "viewer.glb.gz"

#: How lasst's loader says a mesh came without labels (dropped when labels=auto supplies them).
NO_LABELS_WARNING = "no semantic labels"  # PLY/OBJ: "... found for ...", GLB: "... carries no ..."
#: The way on for an unlabelled scene, added to its upload's warnings.
UNLABELLED_HINT = (f"the scene has no labels: upload it again with labels={AUTO_LABELS} to "
                   "predict floor, walls and ceiling from its geometry, or style the whole room "
                   "at once with mask='none'")

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
#: What the upload's mesh field takes: a mesh, or a zip of one with the files it names.
MESH_FIELD_SUFFIXES = (*MESH_SUFFIXES, bundles.ZIP_SUFFIX)
#: Added to lasst's sentence for a file the mesh names and the upload lacks.
MISSING_SIDE_FILE = "which is missing beside"
SEND_SIDE_FILES = ("; send the files the mesh names with it (the upload's files, or the mesh and "
                   "its files in one zip)")
LABEL_SUFFIXES = (".labels.ply", ".ply", ".txt", ".npy", ".xml")
PREDICTED_SUFFIXES = (".txt", ".npy")


def _suffix_from_name(filename: str | None, allowed: Iterable[str]) -> str | None:
    name = (filename or "").lower()
    for suffix in sorted(allowed, key=len, reverse=True):
        if name.endswith(suffix):
            return suffix
    return None


#: Dataset layouts whose file names fix the up axis (lasst.gravity.convention_up): kept in the
#: stored name so the stored mesh says what the uploaded one said.
LAYOUT_SUFFIXES = (".labels.instances.annotated.v2.ply",)


def _mesh_suffix(filename: str | None, head: bytes) -> str:
    name = "." + (filename or "").lower()
    layout = next((s for s in LAYOUT_SUFFIXES if name.endswith(s)), None)
    if layout is not None:
        return layout
    suffix = _suffix_from_name(filename, MESH_SUFFIXES)
    if suffix:
        return suffix
    if head.startswith(b"glTF"):
        return ".glb"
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


def create_scene(session: Session, storage: Storage, meta: SceneCreate, staging_dir: Path,
                 mesh: StagedFile, labels: StagedFile | None = None,
                 predicted: StagedFile | None = None, auto_labels: bool = False,
                 side_files: list[StagedFile] = ()) -> SceneStored:
    """``store_scene``'s scene, new or the one stored before from the same upload."""
    return store_scene(session, storage, meta, staging_dir, mesh, labels, predicted,
                       auto_labels, side_files)[0]


def _by_content(session: Session, digest: str) -> SceneStored | None:
    """The scene stored before from the same upload, still there once a delete of it in flight
    has committed: its row is written first (an update to itself, which waits for a concurrent
    delete's transaction: a row lock on PostgreSQL, the write lock on SQLite), then read in the
    same transaction. A delete that starts later sees this upload's answer as before it."""
    touched = session.execute(update(Scene).where(Scene.content_hash == digest)
                              .values(content_hash=digest))
    row = session.scalar(select(Scene).where(Scene.content_hash == digest)) \
        if touched.rowcount else None
    found = None if row is None else SceneStored.model_validate(row)
    session.commit()
    return found


class _Bundle:
    """A mesh with the files it names: ``side_files`` beside ``mesh``, or a zip as the mesh."""

    def __init__(self, mesh_name: str, mesh_source: Path, files: dict[str, Path],
                 what: str, left_out: list[str] = ()) -> None:
        self.mesh_name = mesh_name
        self.mesh_source = mesh_source
        self.files = files  # the name to store each under -> where it is staged
        self.what = what
        self.left_out = list(left_out)

    @classmethod
    def of(cls, staging_dir: Path, mesh: StagedFile, side_files: list[StagedFile],
           settings) -> "_Bundle | None":
        """None for a mesh alone; Invalid/TooLarge with one sentence."""
        try:
            if bundles.is_zip(mesh.filename, mesh.head):
                if side_files:
                    raise Invalid("send a zip of the mesh and its files alone, without files "
                                  "beside it")
                return cls._unzipped(staging_dir, mesh, settings)
            if not side_files:
                return None
            if len(side_files) > bundles.MAX_FILES:
                raise TooLarge(f"the upload carries {len(side_files)} files beside the mesh, "
                               f"more than {bundles.MAX_FILES}")
            files: dict[str, Path] = {}
            for f in side_files:
                name = bundles.clean_name(f.filename or "", "a file beside the mesh,")
                if not bundles.is_side_file(name):
                    raise Invalid(f"{preview(name)} is not a file a mesh names (a material, "
                                  f"an image or a glTF buffer: {bundles.side_kinds()}); the "
                                  "mesh goes in the mesh field")
                if name in files:
                    raise Invalid(f"{preview(name)} is sent twice beside the mesh")
                files[name] = f.path
            suffix = _mesh_suffix(mesh.filename, mesh.head)
            mesh_name = (bundles.clean_name(mesh.filename, "the mesh").rsplit("/", 1)[-1]
                         if mesh.filename else "mesh" + suffix)
            if _suffix_from_name(mesh_name, MESH_SUFFIXES) is None:
                mesh_name += suffix
            return cls(mesh_name, mesh.path, files, "the upload")
        except bundles.BundleRefused as exc:
            raise (TooLarge if exc.too_large else Invalid)(str(exc)) from None

    @classmethod
    def _unzipped(cls, staging_dir: Path, mesh: StagedFile, settings) -> "_Bundle":
        shown = (mesh.filename or "the zip").replace("\\", "/").rsplit("/", 1)[-1][:80]
        into = staging_dir / ".unpacked"  # a hidden name: no member can be stored under it
        into.mkdir()
        job = bundles.ZipJob(mesh.path, into, shown, settings.max_upload_bytes)
        unpacked = unpack_upload(job, settings.upload_memory_mb, settings.upload_read_s)
        mesh.path.unlink()  # the archive itself is not stored
        base = unpacked.mesh.rsplit("/", 1)[-1]
        return cls(base, into / base, {rel: into / rel for rel in unpacked.files}, shown,
                   unpacked.left_out)

    def place(self, staging_dir: Path, taken: set[str]) -> dict[str, Path]:
        """Move the side files to their names beside the mesh; Invalid where a name is one of
        the scene's own (``taken``)."""
        placed = {}
        for rel, source in self.files.items():
            if rel in taken or rel.split("/", 1)[0] in taken:
                raise Invalid(f"{self.what} holds {preview(rel)}, a name the scene's own files "
                              "use; rename it (and where the mesh names it)")
            target = staging_dir / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(source, target)
            placed[rel] = target
        return placed

    def left_out_warning(self) -> str:
        shown = ", ".join(self.left_out[:5]) + (", ..." if len(self.left_out) > 5 else "")
        return (f"{self.what}: {len(self.left_out)} file(s) no mesh names were not stored "
                f"({shown}); a labels file goes in the labels field")


def store_scene(
    session: Session,
    storage: Storage,
    meta: SceneCreate,
    staging_dir: Path,
    mesh: StagedFile,
    labels: StagedFile | None = None,
    predicted: StagedFile | None = None,
    auto_labels: bool = False,
    side_files: list[StagedFile] = (),
) -> tuple[SceneStored, bool]:
    """Validate the staged files, move them under ``scenes/<id>/`` and insert the row; returns
    (scene, created).

    Content-addressed (``server.scenes.content``): when the same upload was stored before, that
    scene is returned (created False) and nothing new is stored.

    The files are read in a child process (``server.scenes.reading``), never in this one.

    ``side_files``: the files the mesh names (an OBJ's ``.mtl`` and images), each stored beside
    it under its own name, the mesh too; a zip as ``mesh`` is unpacked the same way, in a child
    process (``server.scenes.bundles``). The files of a bundle are listed in
    ``SIDE_FILES_MANIFEST``, which a copy of the mesh from an object store fetches beside it.

    ``auto_labels``: the scene's labels are predicted (``reading.predict_labels``) and written in
    ``lasst label``'s format, the label file and its sidecar, and the sidecar's record is kept on
    the row (``labels_provenance``). On any error nothing is left behind: no row, no file (the
    caller removes ``staging_dir``).
    """
    if auto_labels and labels is not None:
        raise Invalid("send either a labels file or labels=auto, not both")

    scene_id = str(uuid.uuid4())
    replacements: dict[str, str] = {str(staging_dir) + os.sep: "", str(staging_dir): ""}
    settings = get_settings()
    bundle = _Bundle.of(staging_dir, mesh, side_files, settings)
    if bundle is None:
        mesh_name = mesh.filename
        mesh_path = staging_dir / ("mesh" + _mesh_suffix(mesh.filename, mesh.head))
        os.replace(mesh.path, mesh_path)
    else:
        # The files of a bundle name each other: each keeps its name, the mesh too (an app's
        # file name can fix its up axis, lasst.gravity.convention_up).
        mesh_name = bundle.mesh_name
        mesh_path = staging_dir / bundle.mesh_name
        os.replace(bundle.mesh_source, mesh_path)
    replacements[str(mesh_path)] = mesh_name or "the mesh"
    # lasst's messages name a file by its base name too ("no semantic labels found for
    # mesh.ply"): the user uploaded their own file, not ours
    replacements[mesh_path.name] = mesh_name or "the mesh"
    labels_path = predicted_path = None
    if labels is not None:
        labels_path = staging_dir / ("mesh" + _labels_suffix(labels.filename, labels.head))
        if labels_path == mesh_path:
            raise Invalid(f"the mesh {preview(mesh_name)} and its labels would be stored under "
                          "one name; rename the mesh")
        os.replace(labels.path, labels_path)
        replacements[str(labels_path)] = labels.filename or "the labels file"
        replacements[labels_path.name] = labels.filename or "the labels file"
    if predicted is not None:
        predicted_path = staging_dir / ("predicted_labels" + _predicted_suffix(predicted.filename, predicted.head))
        os.replace(predicted.path, predicted_path)
        replacements[str(predicted_path)] = predicted.filename or "the predicted labels file"
        replacements[predicted_path.name] = predicted.filename or "the predicted labels file"
    side_paths: dict[str, Path] = {}
    if bundle is not None:
        from lasst.labeling import confidence_path, sidecar_path

        auto = staging_dir / AUTO_LABELS_FILE
        taken = {p.name for p in (mesh_path, labels_path, predicted_path, auto,
                                  sidecar_path(auto), confidence_path(auto)) if p is not None}
        taken |= {VIEWER_MESH_FILE, SIDE_FILES_MANIFEST}
        side_paths = bundle.place(staging_dir, taken)
    name = meta.name or (mesh_name or "")[:255]
    digest = content_hash(name, meta.dataset, auto_labels, {
        "mesh": mesh_path, "labels": labels_path, "predicted_labels": predicted_path,
        **{f"file:{rel}": path for rel, path in side_paths.items()}})
    stored_before = _by_content(session, digest)
    if stored_before is not None:
        return stored_before, False

    auto_file = staging_dir / AUTO_LABELS_FILE if auto_labels else None

    def shown(message: str) -> str:
        message = _client_message(message, replacements)
        return message + SEND_SIDE_FILES if MISSING_SIDE_FILE in message else message

    summary = read_upload(
        UploadFiles(mesh_path, labels_path, predicted_path, auto_labels,
                    mesh_name or "the mesh", auto_file),
        settings.upload_memory_mb, settings.upload_read_s, shown)
    sidecar = confidence = None
    if auto_labels:
        from lasst.labeling import confidence_path, sidecar_path

        labels_path, sidecar, confidence = auto_file, sidecar_path(auto_file), confidence_path(
            auto_file)
    counts = summary.counts
    predicted_counts = (None if summary.predicted_counts is None
                        else category_counts(summary.predicted_counts))
    warnings = [_client_message(w, replacements) for w in summary.warnings
                if not (auto_labels and NO_LABELS_WARNING in w)]
    if labels is None and not auto_labels and not counts:
        warnings.append(UNLABELLED_HINT)
    if bundle is not None and bundle.left_out:
        warnings.append(bundle.left_out_warning())

    rel = lambda p: storage.scene_file_ref(scene_id, p.name) if p is not None else None  # noqa: E731
    row = Scene(
        id=scene_id,
        dataset=meta.dataset,
        name=name,
        mesh_path=rel(mesh_path),
        labels_path=rel(labels_path),
        predicted_labels_path=rel(predicted_path),
        num_vertices=summary.n_vertices,
        num_faces=summary.n_faces,
        has_colors=summary.has_colors,
        categories=category_counts(counts),
        predicted_categories=predicted_counts,
        warnings=warnings,
        labels_provenance=summary.provenance,
        content_hash=digest,
        created_at=utcnow(),
    )
    # Keep only the files the row names (and the predicted labels' sidecar, and the files the
    # mesh names with their list, which a copy of the mesh fetches beside it), then store the
    # directory (a rename on the local backend, streamed uploads to an object store) and commit.
    keep = {p for p in (mesh_path, labels_path, sidecar, confidence, predicted_path)
            if p is not None} | set(side_paths.values())
    if side_paths:
        manifest = staging_dir / SIDE_FILES_MANIFEST
        manifest.write_text(json.dumps({"files": sorted(side_paths)}))
        keep.add(manifest)
    for p in sorted(staging_dir.rglob("*"), key=lambda q: len(q.parts), reverse=True):
        if p.is_dir():
            if not any(p.iterdir()):
                p.rmdir()
        elif p not in keep:
            p.unlink(missing_ok=True)
    prefix = storage.scene_prefix(scene_id)
    try:
        storage.put_dir(prefix, staging_dir)
        session.add(row)
        session.commit()
    except BaseException as exc:
        session.rollback()
        storage.delete(prefix)
        # The same upload, stored by a concurrent request meanwhile: that scene is the answer.
        stored_before = _by_content(session, digest) if isinstance(exc, IntegrityError) else None
        if stored_before is not None:
            return stored_before, False
        raise
    return SceneStored.model_validate(row), True


def create_scene_from_upload(session: Session, storage: Storage,
                             staged: StagedUpload) -> SceneStored:
    """``store_scene_from_upload``'s scene, new or the one stored before."""
    return store_scene_from_upload(session, storage, staged)[0]


def store_scene_from_upload(session: Session, storage: Storage,
                            staged: StagedUpload) -> tuple[SceneStored, bool]:
    """(scene, created) from a staged upload (``receive_multipart`` with ``UPLOAD_FILES``/
    ``UPLOAD_FIELDS``).

    Checks the upload's fields, then ``store_scene``; the caller removes ``staged``.
    """
    if "mesh" not in staged.files:
        raise Invalid("the upload has no 'mesh' file")
    dataset = staged.fields.get("dataset", "other") or "other"
    if dataset not in DATASETS:
        raise Invalid(f"dataset must be one of {', '.join(DATASETS)}; got {preview(dataset)}")
    name_problem = text_problem(staged.fields.get("name", ""), "the scene name", MAX_NAME)
    if name_problem is not None:
        raise Invalid(name_problem)
    meta = SceneCreate(dataset=dataset, name=staged.fields.get("name", ""))
    labels_value = staged.fields.get("labels")
    if labels_value is not None and labels_value.strip().lower() != AUTO_LABELS:
        raise Invalid(f"labels must be a label file or the value '{AUTO_LABELS}', got "
                      f"{preview(labels_value)}")
    return store_scene(session, storage, meta, staged.dir, staged.uploaded("mesh"),
                       staged.uploaded("labels"), staged.uploaded("predicted_labels"),
                       auto_labels=labels_value is not None,
                       side_files=staged.uploaded_all(SIDE_FILES_FIELD))


def scene_mesh_key(session: Session, storage: Storage, scene_id: str) -> str:
    """The storage key of the scene's gzipped GLB for the viewer (original colours, labels as
    ``_LABEL``), built from its stored files on first use."""
    from server.core.viewer_mesh import cached_gz, scene_glb

    scene = get_scene(session, scene_id)
    key = storage.scene_file_ref(scene.id, VIEWER_MESH_FILE)
    return cached_gz(storage, key, lambda: scene_glb(storage, scene))
def predicted_structure(session: Session, storage: Storage, scene_id: str) -> dict:
    """The labels ``labels=auto`` predicted for a scene, with each vertex's confidence: what a
    page shows in its 3D view. ``{"labels": [...], "confidence": [...] or None, "provenance":
    {...}}``, one entry per vertex; 404 for an unknown scene, 409 for one whose labels were
    uploaded rather than predicted."""
    import numpy as np

    from lasst.labeling import load_confidence

    row = get_scene(session, scene_id)
    if not row.labels_provenance or not row.labels_path:
        raise Conflict(f"scene {scene_id!r} has no predicted labels; upload its mesh with "
                       f"labels={AUTO_LABELS} to predict them")
    try:
        with storage.local_copy(row.labels_path) as path:
            labels = np.loadtxt(path, dtype=np.int64, ndmin=1)
        name = row.labels_provenance.get("confidence_file")
        confidence = None
        if name:
            key = row.labels_path.rsplit("/", 1)[0] + "/" + name
            with storage.local_copy(key) as conf_path:
                confidence = load_confidence(conf_path, len(labels))
    except FileNotFoundError:
        raise Gone(f"the files of scene {scene_id!r} are missing from storage") from None
    return {"labels": labels.tolist(),
            "confidence": None if confidence is None else [round(float(c), 3) for c in confidence],
            "provenance": row.labels_provenance}


#: The setting that names the segmenter for finding object categories (server.core.settings).
SEGMENTER_SETTING = "LASST_SEGMENTER_MODEL"
_WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin", "model.safetensors.index.json",
                 "pytorch_model.bin.index.json")


def segmenter_problem(model: str | None) -> str | None:
    """None when ``model`` (the ``segmenter_model`` setting) names a CLIPSeg model that is here
    to load, else one sentence saying why not and what to set. Reads only its ``config.json``
    and looks for its weight files (a page calls it: no weights are loaded, no hub is asked)."""
    import json

    if not model:
        return (f"no segmentation model is configured: set {SEGMENTER_SETTING} to a CLIPSeg model "
                "(a directory saved with save_pretrained, or a hub id such as "
                "CIDAS/clipseg-rd64-refined already in the local cache) and restart the service")
    path = Path(model).expanduser()
    if path.is_dir():
        config = path / "config.json"
        has_weights = any((path / f).is_file() for f in _WEIGHT_FILES)
    else:
        from huggingface_hub import try_to_load_from_cache

        try:  # a path that is no directory, or a name that is no hub id, is in no cache
            found = try_to_load_from_cache(model, "config.json")
            config = Path(found) if isinstance(found, str) else None
            has_weights = config is not None and any(
                isinstance(try_to_load_from_cache(model, f), str) for f in _WEIGHT_FILES)
        except ValueError:
            config, has_weights = None, False
    where = f"{SEGMENTER_SETTING}={model!r}"
    if config is None or not config.is_file():
        return f"{where} names no model here: no such directory, and not in the local cache"
    try:
        kind = json.loads(config.read_text()).get("model_type")
    except (OSError, ValueError, AttributeError):
        kind = None
    if kind != "clipseg":
        return f"{where} is not a CLIPSeg model (its config.json says {kind!r})"
    if not has_weights:
        return f"{where} has a config.json but no weight files"
    return None


def list_scenes(session: Session, limit: int, offset: int, dataset: str | None = None):
    return page(session, Scene, SceneStored, limit, offset, dataset=dataset)
