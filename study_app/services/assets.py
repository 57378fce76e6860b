"""The meshes a participant's browser fetches: opaque tokens and their GLB cache."""
from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.errors import Invalid, NotFound
from server.core.models import Job, Scene
from server.core.schemas import SceneStored
from server.core.storage import Storage
from server.core.viewer_mesh import cached_gz, result_colors, scene_glb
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


def asset_file(session: Session, study: Study, token: str, storage: Storage,
               light: bool = False) -> str | bytes:
    """The storage key of the gzip-compressed GLB of one asset token, built on first use and
    cached in the storage (``study_cache/``), so every server sees the same cache.

    Both kinds are the scene's geometry in one layout (``server.core.viewer_mesh``): an original
    with the scene's colours, a result with those of the job's ``scene.obj``. The three meshes
    of a trial then have the same length and the same JSON, whatever the condition. No labels:
    the page does not colour by category. A mesh that cannot be converted is ``Invalid`` (a 422
    naming why), never a server error.
    """
    if not token or len(token) > 32 or not all(c in "0123456789abcdef" for c in token):
        raise NotFound("no such asset")
    asset = session.get(Asset, token)
    if asset is None or asset.study_id != study.id:
        raise NotFound("no such asset")
    # A study over methods sends whole meshes, each in its room's one structure (an original
    # shown as a catch trial's candidate too); ``light``: the room under colour payloads.
    if study.methods and not light:
        return _method_study_file(session, study, asset, storage)
    out = storage.viewer_mesh_key(token)
    if storage.exists(out):
        return out
    colors = None
    if asset.job_id is not None:
        job = session.get(Job, asset.job_id)
        obj = storage.result_key(job.result_dir) if job is not None else None
        if obj is None or not storage.exists(obj):
            raise NotFound("the result behind this asset is no longer in storage")
        scene = session.get(Scene, job.scene_id)
    else:
        scene = session.get(Scene, asset.scene_id)
    if scene is None:
        raise NotFound("no such asset")
    try:
        if asset.job_id is not None:
            colors = result_colors(storage, obj)
        return cached_gz(storage, out, lambda: scene_glb(
            storage, SceneStored.model_validate(scene), colors, labels=False))
    except Invalid as exc:
        raise Invalid(f"this mesh cannot be shown in the viewer: {exc}") from None


def _source(asset: Asset) -> tuple[str, str]:
    if asset.result_id is not None:
        return "result", asset.result_id
    return ("job", asset.job_id) if asset.job_id is not None else ("scene", asset.scene_id)


def _method_study_file(session: Session, study: Study, asset: Asset, storage: Storage) -> str:
    """A study over methods: every mesh of one room (the original, lasst's jobs, the uploaded
    results) in the one structure of ``lasst.scene.blind``, filled to one size
    (``server.results.participant``), so no file tells its method by its bytes' count or JSON."""
    from study_app.models import Pair
    from server.results.participant import room_files

    pair = session.scalar(select(Pair).where(Pair.study_id == study.id, (
        (Pair.asset_a == asset.token) | (Pair.asset_b == asset.token)
        | (Pair.asset_original == asset.token))).limit(1))
    if pair is None:
        raise NotFound("no such asset")
    tokens = set()
    for a, b, o in session.execute(select(Pair.asset_a, Pair.asset_b, Pair.asset_original).where(
            Pair.study_id == study.id, Pair.scene_id == pair.scene_id)).all():
        tokens |= {a, b, o}
    room = [session.get(Asset, t) for t in sorted(tokens)]
    keys = room_files(session, storage, pair.scene_id, [_source(a) for a in room],
                      f"study_cache/{study.id}")
    return keys[_source(asset)]
