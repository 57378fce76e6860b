"""Service functions shared by the HTTP routes and the worker task.

Every state change of a job is one conditional ``UPDATE ... WHERE status IN (...)`` so that two
processes (a route and a worker, two workers, a reaper and a worker) can never both win a
transition. A running job is owned by one *attempt* (``jobs.attempts`` at claim time); a worker
may write progress or a final status only while the row still carries its attempt number.
"""
from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import os
import shutil
import socket
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.db import utcnow
from server.models import TERMINAL_STATUSES, Job, Scene
from server.schemas import JobCreate, JobStored, SceneCreate, SceneStored
from server.settings import Settings

log = logging.getLogger("lasst.server")


class ServiceError(Exception):
    """An error a client caused or must know about; ``status_code`` is the HTTP answer."""

    def __init__(self, status_code: int, detail: str) -> None:
        super().__init__(detail)
        self.status_code = status_code
        self.detail = detail


def not_found(what: str, ident: str) -> ServiceError:
    return ServiceError(404, f"{what} {ident!r} not found")


# ================================================================================================
# scenes
# ================================================================================================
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


def category_counts(counts: dict[int, int]) -> list[dict[str, Any]]:
    from lasst.categories import category_name

    return [
        {"id": int(cid), "name": category_name(int(cid)), "vertices": int(n)}
        for cid, n in sorted(counts.items())
        if int(cid) != 0
    ]


@dataclass
class UploadedFile:
    """A file already on disk (staged by the upload parser)."""

    path: Path
    filename: str | None
    head: bytes


def _client_message(message: str, replacements: dict[str, str]) -> str:
    for internal, shown in sorted(replacements.items(), key=lambda kv: -len(kv[0])):
        message = message.replace(internal, shown)
    return message


def _load_scene_files(mesh: Path, labels: Path | None, predicted: Path | None):
    """Validate exactly as ``lasst stylize`` does; returns (scene, predicted_labels or None)."""
    from lasst.scene import load_labels, load_scene

    scene = load_scene(mesh, labels=labels)
    predicted_labels = None
    if predicted is not None:
        predicted_labels = load_labels(predicted, scene.n_vertices)
    return scene, predicted_labels


def load_scene_for_job(settings: Settings, scene_row: SceneStored, mask: str):
    """The ``lasst.scene.Scene`` a job runs on: ground-truth labels, or the predicted ones."""
    import dataclasses

    mesh = settings.data_dir / scene_row.mesh_path
    labels = settings.data_dir / scene_row.labels_path if scene_row.labels_path else None
    predicted = None
    if mask == "predicted":
        if not scene_row.predicted_labels_path:
            raise ServiceError(422, "mask 'predicted' needs a scene uploaded with predicted labels")
        predicted = settings.data_dir / scene_row.predicted_labels_path
    scene, predicted_labels = _load_scene_files(mesh, labels, predicted)
    if predicted_labels is not None:
        scene = dataclasses.replace(scene, labels=predicted_labels)
    return scene


def create_scene(
    session: Session,
    settings: Settings,
    meta: SceneCreate,
    staging_dir: Path,
    mesh: UploadedFile,
    labels: UploadedFile | None = None,
    predicted: UploadedFile | None = None,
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
        scene, predicted_labels = _load_scene_files(mesh_path, labels_path, predicted_path)
    except (SceneError, ValueError) as exc:
        raise ServiceError(422, _client_message(str(exc), replacements)) from None
    except MemoryError:
        raise ServiceError(413, "the scene is too large to load") from None

    counts = scene.categories()
    predicted_counts = None
    if predicted_labels is not None:
        import numpy as np

        ids, n = np.unique(predicted_labels, return_counts=True)
        predicted_counts = category_counts({int(i): int(c) for i, c in zip(ids, n)})
    warnings = [_client_message(w, replacements) for w in scene.warnings]

    final_dir = settings.scenes_dir / scene_id
    settings.scenes_dir.mkdir(parents=True, exist_ok=True)
    rel = lambda p: str(Path("scenes") / scene_id / p.name) if p is not None else None  # noqa: E731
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
    # Keep only the files the row names, then move the directory into place and commit.
    keep = {p for p in (mesh_path, labels_path, predicted_path) if p is not None}
    for p in staging_dir.iterdir():
        if p not in keep:
            p.unlink(missing_ok=True)
    os.replace(staging_dir, final_dir)
    try:
        session.add(row)
        session.commit()
    except BaseException:
        session.rollback()
        shutil.rmtree(final_dir, ignore_errors=True)
        raise
    return SceneStored.model_validate(row)


def get_scene(session: Session, scene_id: str) -> SceneStored:
    row = session.get(Scene, scene_id)
    if row is None:
        raise not_found("scene", scene_id)
    return SceneStored.model_validate(row)


def list_scenes(session: Session, limit: int, offset: int, dataset: str | None = None):
    q = select(Scene)
    cq = select(func.count()).select_from(Scene)
    if dataset:
        q = q.where(Scene.dataset == dataset)
        cq = cq.where(Scene.dataset == dataset)
    total = session.scalar(cq) or 0
    rows = session.scalars(q.order_by(Scene.created_at.desc(), Scene.id).limit(limit).offset(offset))
    return [SceneStored.model_validate(r) for r in rows], total


# ================================================================================================
# jobs: creation, queries, cancel (the API side)
# ================================================================================================
def _request_hash(body: JobCreate) -> str:
    payload = json.dumps(body.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()


def build_job_settings(settings: Settings, body: JobCreate) -> dict[str, Any]:
    """Merge the request over StylizeSettings defaults; ValueError -> 422."""
    from lasst.settings import StylizeSettings

    values: dict[str, Any] = dict(body.options)
    values.update(sampling=body.sampling, mask=body.mask, regularization=body.regularization)
    if body.iterations is not None:
        values["iterations"] = body.iterations
    if body.seed is not None:
        values["seed"] = body.seed
    if body.forbidden is not None:
        values["forbidden"] = list(body.forbidden)
    try:
        st = StylizeSettings.from_dict(values)
    except (ValueError, TypeError) as exc:
        raise ServiceError(422, str(exc)) from None
    if st.iterations > settings.max_iterations:
        raise ServiceError(422, f"iterations must be at most {settings.max_iterations} on this server")
    if st.image_size > 1024:
        raise ServiceError(422, "image_size must be at most 1024")
    return st.to_dict()


def _resolve_prompts(scene: SceneStored, body: JobCreate) -> dict[str, str]:
    from lasst.categories import resolve_category

    present = scene.predicted_categories if body.mask == "predicted" else scene.categories
    if body.mask == "predicted" and present is None:
        raise ServiceError(422, "mask 'predicted' needs a scene uploaded with predicted labels")
    present = present or []
    present_ids = {c.id if hasattr(c, "id") else c["id"] for c in present}
    out: dict[str, str] = {}
    for key, prompt in body.prompts.items():
        try:
            cat = resolve_category(key)
        except ValueError as exc:
            raise ServiceError(422, str(exc)) from None
        if cat.id == 0:
            raise ServiceError(422, "the unlabelled category (0) cannot be styled")
        if cat.name in out:
            raise ServiceError(422, f"category {cat.name!r} is given more than once")
        if cat.id not in present_ids:
            listing = ", ".join(
                f"{c.name if hasattr(c, 'name') else c['name']} "
                f"({c.vertices if hasattr(c, 'vertices') else c['vertices']})"
                for c in present
            ) or "none"
            which = "predicted labels" if body.mask == "predicted" else "scene"
            raise ServiceError(
                422, f"category {cat.name!r} is not in the {which}; present: {listing}"
            )
        out[cat.name] = prompt
    return out


def create_job(
    session: Session, settings: Settings, body: JobCreate, idempotency_key: str | None = None
) -> tuple[JobStored, bool]:
    """Insert a queued job; returns (job, created). The caller enqueues it when created."""
    if idempotency_key is not None:
        idempotency_key = idempotency_key.strip()
        if not idempotency_key or len(idempotency_key) > 255:
            raise ServiceError(422, "Idempotency-Key must be 1 to 255 characters")
    req_hash = _request_hash(body)
    if idempotency_key:
        existing = _by_idempotency_key(session, idempotency_key, req_hash)
        if existing is not None:
            return existing, False
    scene = get_scene(session, body.scene_id)
    prompts = _resolve_prompts(scene, body)
    job_settings = build_job_settings(settings, body)
    now = utcnow()
    row = Job(
        id=str(uuid.uuid4()),
        scene_id=scene.id,
        prompts=prompts,
        forbidden=list(job_settings["forbidden"]),
        settings=job_settings,
        clip_model=settings.clip_model,
        status="queued",
        iterations=job_settings["iterations"],
        category_count=len(prompts),
        idempotency_key=idempotency_key or None,
        request_hash=req_hash,
        cancel_requested=False,
        attempts=0,
        created_at=now,
        enqueued_at=now,
    )
    session.add(row)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        if idempotency_key:
            existing = _by_idempotency_key(session, idempotency_key, req_hash)
            if existing is not None:
                return existing, False
        raise
    return JobStored.model_validate(row), True


def _by_idempotency_key(session: Session, key: str, req_hash: str) -> JobStored | None:
    row = session.scalar(select(Job).where(Job.idempotency_key == key))
    if row is None:
        return None
    if row.request_hash and row.request_hash != req_hash:
        raise ServiceError(409, "this Idempotency-Key was already used for a different request")
    return JobStored.model_validate(row)


def delete_unstarted_job(session: Session, job_id: str) -> None:
    """Undo a job whose message could not be queued (so a retry may create it again)."""
    from sqlalchemy import delete

    session.execute(delete(Job).where(Job.id == job_id, Job.status == "queued", Job.attempts == 0))
    session.commit()


def submit_job(
    session: Session, settings: Settings, body: JobCreate, idempotency_key: str | None = None
) -> tuple[JobStored, bool]:
    job, created = create_job(session, settings, body, idempotency_key)
    if created:
        try:
            enqueue(job.id)
        except Exception as exc:  # noqa: BLE001 - any broker failure means "not queued"
            log.error("could not enqueue job %s: %s", job.id, exc)
            delete_unstarted_job(session, job.id)
            raise ServiceError(503, "the job queue (broker) is unreachable; try again later") from None
    return job, created


def get_job(session: Session, job_id: str) -> JobStored:
    row = session.get(Job, job_id)
    if row is None:
        raise not_found("job", job_id)
    session.refresh(row)
    return JobStored.model_validate(row)


def list_jobs(
    session: Session, limit: int, offset: int, status: str | None = None, scene_id: str | None = None
):
    q = select(Job)
    cq = select(func.count()).select_from(Job)
    if status:
        q = q.where(Job.status == status)
        cq = cq.where(Job.status == status)
    if scene_id:
        q = q.where(Job.scene_id == scene_id)
        cq = cq.where(Job.scene_id == scene_id)
    total = session.scalar(cq) or 0
    rows = session.scalars(q.order_by(Job.created_at.desc(), Job.id).limit(limit).offset(offset))
    return [JobStored.model_validate(r) for r in rows], total


def request_cancel(session: Session, job_id: str) -> JobStored:
    """Cancel a queued job at once; flag a running one (its task stops at the next iteration)."""
    now = utcnow()
    res = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status == "queued")
        .values(status="cancelled", cancel_requested=True, finished_at=now)
    )
    if res.rowcount == 0:
        session.execute(
            update(Job).where(Job.id == job_id, Job.status == "running").values(cancel_requested=True)
        )
    session.commit()
    job = get_job(session, job_id)
    if job.status in ("succeeded", "failed"):
        raise ServiceError(409, f"job {job_id!r} already {job.status}; nothing to cancel")
    return job


def result_file(settings: Settings, job: JobStored, name: str) -> Path:
    from server.schemas import RESULT_FILES

    if name not in RESULT_FILES:
        raise not_found("result file", name)
    if job.status != "succeeded" or not job.result_dir:
        raise ServiceError(409, f"job {job.id!r} is {job.status}; results exist once it succeeded")
    path = settings.data_dir / job.result_dir / RESULT_FILES[name]
    if not path.is_file():
        raise ServiceError(410, f"the result file {name} of job {job.id!r} is missing from storage")
    return path


# ================================================================================================
# queue
# ================================================================================================
def enqueue(job_id: str) -> None:
    from worker.app import send_job

    send_job(job_id)


def enqueue_many(job_ids: Iterable[str]) -> list[str]:
    sent = []
    for job_id in job_ids:
        try:
            enqueue(job_id)
            sent.append(job_id)
        except Exception as exc:  # noqa: BLE001
            log.error("could not enqueue job %s: %s", job_id, exc)
    return sent


# ================================================================================================
# jobs: the worker side
# ================================================================================================
def worker_name(pid: int | None = None) -> str:
    return f"{socket.gethostname()}:{pid if pid is not None else os.getpid()}"


@dataclass(frozen=True)
class Claim:
    job: JobStored
    attempt: int


def claim_job(session: Session, settings: Settings, job_id: str, worker: str) -> Claim | None:
    """Take ownership of a queued job, or of a running one whose worker stopped beating.

    Returns None when the job is not (or no longer) ours to run: missing, finished, cancelled, or
    running under a live worker. A queued job whose cancel was requested becomes cancelled.
    """
    now = utcnow()
    cutoff = now - dt.timedelta(seconds=settings.heartbeat_stale_s)
    row = session.get(Job, job_id)
    if row is None:
        log.warning("job %s does not exist; dropping its message", job_id)
        return None
    session.refresh(row)
    if row.status in TERMINAL_STATUSES:
        return None
    if row.cancel_requested:
        _finish_cancelled_unowned(session, job_id)
        return None
    if row.attempts >= settings.max_attempts:
        session.execute(
            update(Job)
            .where(Job.id == job_id, Job.status.in_(("queued", "running")),
                   (Job.status == "queued") | (Job.heartbeat_at < cutoff) | (Job.heartbeat_at.is_(None)))
            .values(status="failed", finished_at=now,
                    error=f"the job was started {row.attempts} times and its worker stopped each time")
        )
        session.commit()
        return None
    res = session.execute(
        update(Job)
        .where(
            Job.id == job_id,
            Job.cancel_requested.is_(False),
            (Job.status == "queued")
            | ((Job.status == "running") & ((Job.heartbeat_at < cutoff) | Job.heartbeat_at.is_(None))),
        )
        .values(
            status="running",
            attempts=Job.attempts + 1,
            worker=worker,
            clip_model=settings.clip_model,
            started_at=now,
            heartbeat_at=now,
            finished_at=None,
            error=None,
            iteration=None,
            loss=None,
            category_index=None,
            category_name=None,
        )
    )
    session.commit()
    if res.rowcount != 1:
        return None
    job = get_job(session, job_id)
    return Claim(job=job, attempt=job.attempts)


def _finish_cancelled_unowned(session: Session, job_id: str) -> None:
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status == "queued")
        .values(status="cancelled", finished_at=utcnow())
    )
    session.commit()


def _owned(job_id: str, attempt: int):
    return (Job.id == job_id, Job.attempts == attempt, Job.status == "running")


def heartbeat(
    session: Session, job_id: str, attempt: int, progress: dict[str, Any] | None = None
) -> tuple[bool, bool]:
    """Write progress + heartbeat; returns (still_owned, cancel_requested)."""
    values: dict[str, Any] = {"heartbeat_at": utcnow()}
    if progress:
        values.update(progress)
    res = session.execute(update(Job).where(*_owned(job_id, attempt)).values(**values))
    session.commit()
    if res.rowcount != 1:
        return False, True
    cancel = session.scalar(select(Job.cancel_requested).where(Job.id == job_id))
    return True, bool(cancel)


def cancel_requested(session: Session, job_id: str) -> bool:
    return bool(session.scalar(select(Job.cancel_requested).where(Job.id == job_id)))


def finish_job(
    session: Session,
    job_id: str,
    attempt: int,
    status: str,
    *,
    error: str | None = None,
    clip_score: float | None = None,
    timings: dict[str, Any] | None = None,
    result_dir: str | None = None,
    progress: dict[str, Any] | None = None,
) -> bool:
    """Final transition of an owned running job; False when another attempt took it over."""
    if status not in TERMINAL_STATUSES:
        raise ValueError(f"not a final status: {status}")
    values: dict[str, Any] = {"status": status, "finished_at": utcnow(), "error": error}
    if clip_score is not None:
        values["clip_score"] = clip_score
    if timings is not None:
        values["timings"] = timings
    if result_dir is not None:
        values["result_dir"] = result_dir
    if progress:
        values.update(progress)
    res = session.execute(update(Job).where(*_owned(job_id, attempt)).values(**values))
    session.commit()
    return res.rowcount == 1


def requeue_stale_jobs(session: Session, settings: Settings, stale_s: float | None = None) -> list[str]:
    """Running jobs whose heartbeat stopped go back to queued (and should be re-sent).

    Jobs that already used up ``max_attempts`` fail instead; stale jobs with a cancel request
    become cancelled.
    """
    stale = settings.heartbeat_stale_s if stale_s is None else stale_s
    now = utcnow()
    cutoff = now - dt.timedelta(seconds=stale)
    stale_filter = (Job.status == "running") & ((Job.heartbeat_at < cutoff) | Job.heartbeat_at.is_(None))
    ids = list(session.scalars(select(Job.id).where(stale_filter)))
    requeued: list[str] = []
    for job_id in ids:
        session.execute(
            update(Job)
            .where(Job.id == job_id, stale_filter, Job.cancel_requested.is_(True))
            .values(status="cancelled", finished_at=now, worker=None)
        )
        session.execute(
            update(Job)
            .where(Job.id == job_id, stale_filter, Job.attempts >= settings.max_attempts)
            .values(
                status="failed",
                finished_at=now,
                worker=None,
                error=f"the job was started {settings.max_attempts} times and its worker stopped each time",
            )
        )
        res = session.execute(
            update(Job)
            .where(Job.id == job_id, stale_filter)
            .values(status="queued", worker=None, enqueued_at=now)
        )
        session.commit()
        if res.rowcount == 1:
            log.warning("job %s: its worker stopped; queued again", job_id)
            requeued.append(job_id)
    return requeued


def requeue_jobs_of_worker(session: Session, worker: str) -> list[str]:
    """A supervisor that saw its worker process die puts that worker's running jobs back."""
    now = utcnow()
    ids = list(session.scalars(select(Job.id).where(Job.status == "running", Job.worker == worker)))
    out = []
    for job_id in ids:
        res = session.execute(
            update(Job)
            .where(Job.id == job_id, Job.status == "running", Job.worker == worker)
            .values(status="queued", worker=None, enqueued_at=now)
        )
        session.commit()
        if res.rowcount == 1:
            out.append(job_id)
    return out


def queued_job_ids(session: Session) -> list[str]:
    return list(session.scalars(select(Job.id).where(Job.status == "queued").order_by(Job.created_at)))


def recover_jobs(session: Session, settings: Settings, stale_s: float | None = None) -> list[str]:
    """Startup recovery: orphaned running jobs back to queued, then (re)send every queued job.

    Sending a job twice is harmless: only one claim can succeed, the other message is dropped.
    """
    requeue_stale_jobs(session, settings, stale_s)
    return enqueue_many(queued_job_ids(session))
