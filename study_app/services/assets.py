"""The meshes a participant's browser fetches: opaque tokens and their GLB cache."""
from __future__ import annotations

import gzip
import tempfile

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.errors import Invalid, NotFound
from server.core.models import Job, Scene
from server.core.storage import Storage
from study_app.models import Asset, Study, new_token


def asset_token(session: Session, study: Study, *, job_id: str | None = None,
                scene_id: str | None = None) -> str:
    """The study's token of a job's result (``job_id``) or of a scene's original (``scene_id``)."""
    cond = Asset.job_id == job_id if job_id else Asset.scene_id == scene_id
    token = session.scalar(select(Asset.token).where(Asset.study_id == study.id, cond))
    if token:
        return token
    a = Asset(token=new_token(), study_id=study.id, job_id=job_id, scene_id=scene_id)
    session.add(a)
    session.flush()
    return a.token


def asset_file(session: Session, study: Study, token: str, storage: Storage) -> str:
    """The storage key of the gzip-compressed GLB of one asset token, built on first use and
    cached in the storage (``study_cache/``), so every server sees the same cache.

    A result asset is converted from the job's ``scene.obj``; an original asset from the
    scene's uploaded mesh (read with ``lasst.scene.load_scene``, which knows every layout). A
    mesh that cannot be converted is ``Invalid`` (a 422 naming why), never a server error.
    """
    from lasst.scene import SceneError, load_scene

    from study_app import export

    if not token or len(token) > 32 or not all(c in "0123456789abcdef" for c in token):
        raise NotFound("no such asset")
    asset = session.get(Asset, token)
    if asset is None or asset.study_id != study.id:
        raise NotFound("no such asset")
    out = storage.viewer_mesh_key(token)
    if storage.exists(out):
        return out
    try:
        if asset.job_id is not None:
            job = session.get(Job, asset.job_id)
            obj = storage.result_key(job.result_dir) if job is not None else None
            if obj is None or not storage.exists(obj):
                raise NotFound("the result behind this asset is no longer in storage")
            with storage.local_copy(obj) as path:
                vertices, faces, colors = export.read_obj(path)
        else:
            scene = session.get(Scene, asset.scene_id)
            if scene is None:
                raise NotFound("no such asset")
            with storage.local_copy(scene.mesh_path) as path:
                loaded = load_scene(path)
            vertices, faces, colors = loaded.vertices, loaded.faces, loaded.colors
        _store_gz(storage, out, export.glb_bytes(vertices, faces, colors))
        return out
    except (export.MeshExportError, SceneError) as exc:
        raise Invalid(f"this mesh cannot be shown in the viewer: {exc}") from None


def _store_gz(storage: Storage, key: str, payload: bytes) -> None:
    """gzip(payload) through a temporary file, then stored in one write."""
    with tempfile.TemporaryFile() as fh:
        with gzip.GzipFile(fileobj=fh, mode="wb", compresslevel=6, mtime=0) as gz:
            gz.write(payload)
        fh.seek(0)
        storage.write(key, fh)
