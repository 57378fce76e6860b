"""The files a study over methods sends of one room: every method's result, lasst's jobs, and
the original, in the one structure of ``lasst.scene.blind``, filled to one size.

A source is ``("scene", id)`` (the original room, its own colours), ``("job", id)`` (a lasst
job: the scene's geometry with the colours of its ``scene.obj``) or ``("result", id)`` (an
uploaded result: its participant mesh, stored with it). The sources of one room are padded to
one :class:`~lasst.scene.blind.Layout` and their gzip members filled to the largest one's
length, so every file of the room is the same number of bytes on the wire and, inflated, the
same length with the same GLB JSON: only the look differs.
"""
from __future__ import annotations

import hashlib
import json

import numpy as np
from sqlalchemy.orm import Session

from server.core.errors import Gone, Invalid, NotFound
from server.core.models import Job, MethodResult, Scene
from server.core.scene_files import load_scene_for_job
from server.core.schemas import SceneStored
from server.core.storage import Storage
from server.core.viewer_mesh import result_colors
from server.results.schemas import ResultStored

SOURCE_KINDS = ("scene", "job", "result")


def _load(storage: Storage, scene_row: Scene, loaded: dict):
    from lasst.scene import SceneError

    if scene_row.id not in loaded:
        try:
            loaded[scene_row.id] = load_scene_for_job(
                storage, SceneStored.model_validate(scene_row), "gt")
        except (SceneError, ValueError) as exc:
            raise Invalid(f"the mesh of scene {scene_row.id!r} cannot be read: {exc}") from None
    return loaded[scene_row.id]


def _scene_mesh(storage: Storage, scene_row: Scene, colors: np.ndarray | None, loaded: dict):
    from lasst.scene.blind import ParticipantMesh

    scene = _load(storage, scene_row, loaded)
    c = scene.colors if colors is None else colors
    if len(c) != scene.n_vertices:
        raise Invalid(f"the result has {len(c)} vertex colours but scene {scene_row.id!r} has "
                      f"{scene.n_vertices} vertices")
    return ParticipantMesh(vertices=scene.vertices, faces=scene.faces, colors=c)


def source_mesh(session: Session, storage: Storage, scene_id: str, source: tuple[str, str],
                loaded: dict | None = None):
    """The participant mesh of one source of ``scene_id`` (see the module's docstring);
    ``loaded`` keeps the scene read once for several sources."""
    loaded = {} if loaded is None else loaded
    from server.results.service import participant_mesh_of

    kind, ident = source
    scene_row = session.get(Scene, scene_id)
    if scene_row is None:
        raise NotFound(f"scene {scene_id!r} not found")
    if kind == "scene" and ident == scene_id:
        return _scene_mesh(storage, scene_row, None, loaded)
    if kind == "job":
        job = session.get(Job, ident)
        obj = storage.result_key(job.result_dir) if job is not None else None
        if job is None or job.scene_id != scene_id or obj is None or not storage.exists(obj):
            raise Gone(f"the result of job {ident!r} is not in storage")
        return _scene_mesh(storage, scene_row, result_colors(storage, obj), loaded)
    if kind == "result":
        row = session.get(MethodResult, ident)
        if row is None or row.scene_id != scene_id:
            raise NotFound(f"result {ident!r} of scene {scene_id!r} not found")
        return participant_mesh_of(storage, ResultStored.model_validate(row))
    raise Invalid(f"a source is one of {', '.join(SOURCE_KINDS)} with an id, got {source!r}")


def room_files(session: Session, storage: Storage, scene_id: str,
               sources: list[tuple[str, str]], prefix: str) -> dict[tuple[str, str], str]:
    """The storage key of each source's filled gzip GLB, all of one length, built once under
    ``prefix`` (one directory per set of sources: a study's room) and reused after."""
    from lasst.scene.blind import Layout, gzip_size, gzip_to_size, participant_glb

    unique = sorted(set(sources))
    digest = hashlib.sha256(json.dumps([scene_id, unique]).encode()).hexdigest()[:24]
    base = f"{prefix.rstrip('/')}/{digest}"
    keys = {s: f"{base}/{s[0]}-{hashlib.sha256(s[1].encode()).hexdigest()[:24]}.glb.gz"
            for s in unique}
    if all(storage.exists(k) for k in keys.values()):
        return keys
    loaded: dict = {}
    meshes = {s: source_mesh(session, storage, scene_id, s, loaded) for s in unique}
    layout = Layout.of(list(meshes.values()))
    glbs = {s: participant_glb(m, layout) for s, m in meshes.items()}
    size = max(gzip_size(b) for b in glbs.values()) + 2
    for s, data in glbs.items():
        storage.write(keys[s], gzip_to_size(data, size))
    return keys
