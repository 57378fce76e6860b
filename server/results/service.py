"""The results room's service: store a result of a scene made by other code, after checking that
it is that scene's room; list and read results (deleting one crosses domains: a study may show
it, ``server.deletion.cascade``).

An upload (``receive_multipart`` with ``UPLOAD_FILES``/``UPLOAD_FIELDS``) carries the mesh and
the files it names (an OBJ's MTL and images, a glTF's buffers and images) under their own names,
a ``method`` name, ``prompts`` as a JSON object and optional ``notes``. The mesh is read by
lasst's loaders under the scene uploads' budget (``Settings.scene_budget``), in a child process
with the upload memory and time limits (``server.results.reading``), exactly as a scene is, and lies in the scene's frame after the same normalisation (an up axis turned to +z). It
must be the scene's room (``lasst.scene.sameroom``): refused otherwise, with the distance
measured, the tolerance and the likely cause, and nothing stored.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import uuid
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core.db import utcnow
from server.core.errors import Gone, Invalid, not_found
from server.core.models import MethodResult
from server.core.rows import check_offset, get_scene
from server.core.scene_files import scene_file_copies
from server.core.schemas import SceneStored
from server.core.settings import get_settings
from server.core.storage import Storage
from server.core.text import check_prompts, preview, text_problem
from server.results.reading import ResultFiles, summarise_result
from server.results.schemas import ResultStored
from server.scenes.reading import read_in_child
from server.scenes.uploads import StagedFile, StagedUpload

#: The files of an upload: the mesh, and up to eight files it names, each under its own name.
SIDE_FIELDS = tuple(f"file{i}" for i in range(1, 9))
UPLOAD_FILES = frozenset({"mesh", *SIDE_FIELDS})
UPLOAD_FIELDS = frozenset({"method", "prompts", "notes"})
MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
#: The method lasst's own jobs are results of: no upload may take the name.
LASST_METHOD = "lasst"
METHOD_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,63}")
_FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._ -]{0,127}")
#: Where the mesh a study shows is kept, beside the uploaded files.
CANONICAL_FILE = "participant.npz"
MAX_NOTES = 4000


def check_method(value: str) -> str:
    """A method's name: letters, digits, ``.``, ``_``, ``+``, ``-``; not lasst's own."""
    name = (value or "").strip()
    if not METHOD_PATTERN.fullmatch(name):
        raise Invalid("the method must be a name of 1 to 64 letters, digits, '.', '_', '+' or "
                      f"'-' (such as 'text2mesh'), got {preview(value)}")
    if name.lower() == LASST_METHOD:
        raise Invalid(f"method '{LASST_METHOD}' is lasst's own: its results are the service's "
                      "jobs, not uploads; name the method that made this result")
    return name


def resolve_result_prompts(raw: str | None) -> dict[str, str]:
    """``{NYU40 name: text}`` from the ``prompts`` field (a JSON object of category -> text)."""
    from lasst.prompts import PromptError, resolve_prompts

    if raw is None or not raw.strip():
        raise Invalid('the upload has no prompts: send prompts as a JSON object such as '
                      '{"floor": "wooden floor"}')
    try:
        value = json.loads(raw)
    except ValueError:
        raise Invalid(f"prompts is not JSON: {preview(raw)}") from None
    if not isinstance(value, dict) or not value or not all(
            isinstance(v, str) for v in value.values()):
        raise Invalid('prompts must be a JSON object of category -> text, such as '
                      '{"floor": "wooden floor"}')
    try:
        specs = resolve_prompts(check_prompts(value), {}, whole_room=True)
    except (PromptError, ValueError) as exc:
        raise Invalid(str(exc)) from None
    return {spec.category.name: spec.label for spec in specs}


def _stored_name(staged: StagedFile, field: str) -> str:
    if field == "mesh":
        name = (staged.filename or "").lower()
        suffix = next((s for s in MESH_SUFFIXES if name.endswith(s)), None)
        if suffix is None:
            head = staged.head
            suffix = (".glb" if head.startswith(b"glTF") else ".ply" if head.startswith(b"ply")
                      else ".obj")
        return "mesh" + suffix
    name = os.path.basename((staged.filename or "").replace("\\", "/"))
    if not _FILE_NAME.fullmatch(name) or name.lower().startswith("mesh."):
        raise Invalid(f"field {field!r} must be a file named as the mesh names it (letters, "
                      f"digits, '.', '_', '-', ' '), got {preview(staged.filename)}")
    return name


def _content_hash(scene_id: str, method: str, prompts: dict[str, str],
                  files: dict[str, Path]) -> str:
    h = hashlib.sha256(json.dumps({"scene": scene_id, "method": method, "prompts": prompts},
                                  sort_keys=True).encode())
    for name in sorted(files):
        digest = hashlib.sha256()
        with open(files[name], "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
        h.update(f"\n{name}\n{digest.hexdigest()}".encode())
    return h.hexdigest()


def _by_content(session: Session, digest: str) -> ResultStored | None:
    row = session.scalar(select(MethodResult).where(MethodResult.content_hash == digest))
    return None if row is None else ResultStored.model_validate(row)


def store_result(session: Session, storage: Storage, scene_id: str,
                 staged: StagedUpload) -> tuple[ResultStored, bool]:
    """Validate and store an uploaded result of ``scene_id``; returns (result, created).

    The same files, method and prompts for the same scene again are the result stored the
    first time (created False; nothing new is stored). On any error nothing is stored (the
    caller removes ``staged``)."""
    scene_row = get_scene(session, scene_id)
    if "mesh" not in staged.files:
        raise Invalid("the upload has no 'mesh' file")
    method = check_method(staged.fields.get("method", ""))
    prompts = resolve_result_prompts(staged.fields.get("prompts"))
    notes = staged.fields.get("notes", "").strip()
    problem = text_problem(notes, "the notes", MAX_NOTES)
    if problem is not None:
        raise Invalid(problem)
    files: dict[str, Path] = {}
    shown: dict[str, str] = {}
    for field in ("mesh", *SIDE_FIELDS):
        part = staged.uploaded(field)
        if part is None:
            continue
        name = _stored_name(part, field)
        if name in files:
            raise Invalid(f"two files of the upload are named {preview(name)}")
        files[name] = staged.dir / name
        os.replace(part.path, files[name])
        shown[name] = part.filename or name
    mesh_name = next(n for n in files if n.startswith("mesh."))
    digest = _content_hash(scene_id, method, prompts, files)
    stored_before = _by_content(session, digest)
    if stored_before is not None:
        return stored_before, False

    def client(message: str) -> str:
        message = message.replace(str(staged.dir) + os.sep, "").replace(str(staged.dir), "")
        return message.replace(mesh_name, shown[mesh_name])

    settings = get_settings()
    with scene_file_copies(storage, SceneStored.model_validate(scene_row), "gt") as (
            scene_mesh, scene_labels, _):
        summary = read_in_child(summarise_result, ResultFiles(
            mesh=files[mesh_name], mesh_name=shown[mesh_name], scene_id=scene_id,
            scene_mesh=scene_mesh, scene_labels=scene_labels,
            canonical=staged.dir / CANONICAL_FILE, budget=settings.scene_budget),
            settings.upload_memory_mb, settings.upload_read_s, client, "reading the result")
    warnings = [client(w) for w in summary.warnings]
    result_id = str(uuid.uuid4())
    prefix = Storage.method_result_prefix(result_id)
    row = MethodResult(
        id=result_id, scene_id=scene_id, method=method, prompts=prompts, notes=notes,
        mesh_path=f"{prefix}/{mesh_name}",
        files=[mesh_name, *sorted(n for n in files if n != mesh_name)],
        canonical_path=f"{prefix}/{CANONICAL_FILE}", colour_kind=summary.colour_kind,
        num_vertices=summary.n_vertices, num_faces=summary.n_faces,
        distance=summary.distance, tolerance=summary.tolerance, warnings=warnings,
        content_hash=digest, created_at=utcnow())
    try:
        storage.put_dir(prefix, staged.dir, last=CANONICAL_FILE)
        session.add(row)
        session.commit()
    except BaseException as exc:
        session.rollback()
        storage.delete(prefix)
        stored_before = _by_content(session, digest) if isinstance(exc, IntegrityError) else None
        if stored_before is not None:
            return stored_before, False
        raise
    return ResultStored.model_validate(row), True


def get_result(session: Session, result_id: str) -> ResultStored:
    row = session.get(MethodResult, result_id)
    if row is None:
        raise not_found("result", result_id)
    return ResultStored.model_validate(row)


def list_results(session: Session, limit: int, offset: int, scene_id: str | None = None,
                 method: str | None = None) -> tuple[list[ResultStored], int]:
    """Results, oldest first (a scene's list reads in upload order), filtered when given."""
    check_offset(offset)
    where = [c for c in (MethodResult.scene_id == scene_id if scene_id else None,
                         MethodResult.method == method if method else None) if c is not None]
    total = session.scalar(select(func.count()).select_from(MethodResult).where(*where)) or 0
    rows = session.scalars(select(MethodResult).where(*where)
                           .order_by(MethodResult.created_at, MethodResult.id)
                           .limit(limit).offset(offset))
    return [ResultStored.model_validate(r) for r in rows], total


#: The viewer's GLB of a result, built on first request, beside its files (deleted with them).
VIEWER_FILE = "viewer.glb.gz"


def participant_mesh_of(storage: Storage, result: ResultStored):
    """The stored mesh a study shows of a result (``lasst.scene.blind.ParticipantMesh``)."""
    from lasst.scene.blind import ParticipantMesh

    try:
        with storage.local_copy(result.canonical_path) as path:
            return ParticipantMesh.load(path)
    except FileNotFoundError:
        raise Gone(f"the files of result {result.id!r} are missing from storage") from None


def result_mesh_key(session: Session, storage: Storage, result_id: str) -> str:
    """The storage key of a result's gzipped GLB for a 3D viewer: the participant mesh in the
    structure every study mesh has (``lasst.scene.blind``), padded to itself alone."""
    from lasst.scene.blind import Layout, participant_glb
    from server.core.viewer_mesh import cached_gz

    result = get_result(session, result_id)
    key = f"{Storage.method_result_prefix(result.id)}/{VIEWER_FILE}"

    def build() -> bytes:
        mesh = participant_mesh_of(storage, result)
        return participant_glb(mesh, Layout.of([mesh]))

    return cached_gz(storage, key, build)
