"""The meshes a participant's browser fetches: opaque tokens and their GLB cache."""
from __future__ import annotations

from pathlib import Path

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


def asset_file(session: Session, study: Study, token: str, storage: Storage) -> Path:
    """The gzip-compressed GLB of one asset token, built on first use and cached on disk.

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
    out = storage.viewer_mesh(token)
    if out.is_file():
        return out
    try:
        if asset.job_id is not None:
            job = session.get(Job, asset.job_id)
            obj = storage.result_file(job.result_dir) if job is not None else None
            if obj is None or not obj.is_file():
                raise NotFound("the result behind this asset is no longer on disk")
            return export.obj_to_glb_gz(obj, out)
        scene = session.get(Scene, asset.scene_id)
        if scene is None:
            raise NotFound("no such asset")
        loaded = load_scene(storage.resolve(scene.mesh_path))
        export.write_gz_atomic(out, export.glb_bytes(loaded.vertices, loaded.faces, loaded.colors))
        return out
    except (export.MeshExportError, SceneError) as exc:
        raise Invalid(f"this mesh cannot be shown in the viewer: {exc}") from None
