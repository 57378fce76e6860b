"""The jobs domain's service: turn a request into a queued job, list jobs, find result files.

Status changes (cancel, and everything the worker does) belong to ``server.jobs.lifecycle``.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.errors import Conflict, Gone, Invalid, NotFound, Unavailable, not_found
from server.core.models import Experiment, ExperimentJob, Job, JobLosses
from server.core.rows import by_idempotency_key, commit_or_existing, get_job, get_scene, page
from server.core.scene_files import PREDICTED_MISSING
from server.core.schemas import JobStored, SceneStored
from server.core.settings import Settings
from server.core.storage import RESULT_FILES, TEXTURED_RESULT_FILES, Storage
from server.core.text import MAX_IDEMPOTENCY_KEY, text_problem
from server.jobs import lifecycle
from server.jobs.job_settings import check_job_memory, check_prompts_fit, full_settings
from server.jobs.schemas import JobCreate
from server.jobs.workers import live_workers, model_unready

__all__ = ["download_name", "experiment_cells", "get_job", "get_losses", "get_run_clock", "list_jobs",
           "queue_outlook", "queue_places", "queue_public", "result_glb_gz_key", "result_key",
           "result_response", "submit_job"]

def _request_hash(body: JobCreate) -> str:
    payload = json.dumps(body.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()


def build_job_settings(settings: Settings, body: JobCreate) -> dict[str, Any]:
    """The request over lasst's defaults: every value the job runs with."""
    values: dict[str, Any] = dict(body.options)
    values.update(sampling=body.sampling, mask=body.mask, regularization=body.regularization)
    for name in ("iterations", "seed", "forbidden"):
        if getattr(body, name) is not None:
            values[name] = getattr(body, name)
    job_settings = full_settings(values)
    if job_settings["iterations"] > settings.max_iterations:
        raise Invalid(f"iterations must be at most {settings.max_iterations} on this server")
    return job_settings


def _resolve_prompts(scene: SceneStored, body: JobCreate) -> dict[str, str]:
    """``{NYU40 name: prompt}``, checked by lasst against the categories the job's labels have."""
    from lasst.prompts import PromptError, resolve_prompts

    predicted = body.mask == "predicted"
    if predicted and scene.predicted_categories is None:
        raise Invalid(PREDICTED_MISSING)
    present = scene.predicted_categories if predicted else scene.categories
    try:
        specs = resolve_prompts(body.prompts, {c.id: c.vertices for c in present},
                                whole_room=body.mask == "none")
    except PromptError as exc:
        raise Invalid(f"with the scene's predicted labels: {exc}" if predicted else str(exc)) from None
    return {spec.category.name: spec.label for spec in specs}


def _by_idempotency_key(session: Session, key: str, req_hash: str) -> JobStored | None:
    row = by_idempotency_key(session, Job, key, req_hash)
    return None if row is None else JobStored.model_validate(row)


def create_job(session: Session, settings: Settings, body: JobCreate,
               idempotency_key: str | None = None) -> tuple[JobStored, bool]:
    """Insert a queued job; returns (job, created). ``submit_job`` also sends it."""
    if idempotency_key is not None:
        problem = text_problem(idempotency_key, "Idempotency-Key", MAX_IDEMPOTENCY_KEY)
        if problem is not None:
            raise Invalid(problem)
        idempotency_key = idempotency_key.strip()
        if not idempotency_key:
            raise Invalid(f"Idempotency-Key must be 1 to {MAX_IDEMPOTENCY_KEY} characters")
    req_hash = _request_hash(body)
    if idempotency_key:
        existing = _by_idempotency_key(session, idempotency_key, req_hash)
        if existing is not None:
            return existing, False
    scene = get_scene(session, body.scene_id)
    prompts = _resolve_prompts(scene, body)
    job_settings = build_job_settings(settings, body)
    check_prompts_fit(prompts.items(), job_settings, settings.clip_model)
    check_job_memory(job_settings, scene.num_vertices, scene.num_faces, settings.max_job_memory_mb)
    unready = model_unready(live_workers(session, settings), settings.clip_model)
    if unready is not None:
        raise Unavailable(f"no worker can run jobs: {unready}")
    row = lifecycle.new_job(
        scene_id=scene.id,
        prompts=prompts,
        forbidden=list(job_settings["forbidden"]),
        settings=job_settings,
        clip_model=settings.clip_model,
        iterations=job_settings["iterations"],
        category_count=len(prompts),
        idempotency_key=idempotency_key or None,
        request_hash=req_hash,
    )
    session.add(row)
    existing = commit_or_existing(session, Job, idempotency_key, req_hash)
    if existing is not None:
        return JobStored.model_validate(existing), False
    return JobStored.model_validate(row), True


def submit_job(session: Session, settings: Settings, body: JobCreate,
               idempotency_key: str | None = None) -> tuple[JobStored, bool]:
    """Create the job and send it (a job the broker cannot take is not kept: 503)."""
    job, created = create_job(session, settings, body, idempotency_key)
    if created:
        lifecycle.enqueue_new(session, job.id)
    return job, created


def list_jobs(session: Session, limit: int, offset: int, status: str | None = None,
              scene_id: str | None = None):
    return page(session, Job, JobStored, limit, offset, status=status, scene_id=scene_id)


def experiment_cells(session: Session, job_ids: list[str]) -> dict[str, list[dict[str, Any]]]:
    """For each of the jobs that is a cell of an experiment: the experiments (id, name) and the
    cell's variant and seed, in the order the experiments were created."""
    if not job_ids:
        return {}
    rows = session.execute(
        select(ExperimentJob.job_id, Experiment.id, Experiment.name, ExperimentJob.variant,
               ExperimentJob.seed)
        .join(Experiment, Experiment.id == ExperimentJob.experiment_id)
        .where(ExperimentJob.job_id.in_(job_ids))
        .order_by(Experiment.created_at, ExperimentJob.variant_index, ExperimentJob.seed))
    out: dict[str, list[dict[str, Any]]] = {}
    for job_id, exp_id, name, variant, seed in rows:
        out.setdefault(job_id, []).append({"experiment_id": exp_id, "name": name,
                                           "variant": variant, "seed": seed})
    return out


def download_name(job_id: str, name: str) -> str:
    """The file name a result downloads as: ``<job id>-<name>``; the textured OBJ's files
    (OBJ, MTL, PNG: each names the next) keep the names they were written with."""
    if name in TEXTURED_RESULT_FILES and not name.endswith(".glb"):
        return TEXTURED_RESULT_FILES[name]
    return f"{job_id}-{name}"


def get_losses(session: Session, job_id: str) -> dict[str, Any]:
    """The job's loss curve (``{"categories": [...]}``; empty before its first iteration)."""
    get_job(session, job_id)
    history = session.scalar(select(JobLosses.history).where(JobLosses.job_id == job_id))
    return history or {"categories": []}


def get_run_clock(session: Session, job_id: str) -> dict[str, Any] | None:
    """Where the running job's time went (``server.jobs.progress.RunClock.snapshot``), or None."""
    return session.scalar(select(JobLosses.clock).where(JobLosses.job_id == job_id))


def result_key(storage: Storage, job: JobStored, name: str) -> str:
    """The storage key of one result file (``name`` as the API calls it) of a succeeded job."""
    files = {**RESULT_FILES, **TEXTURED_RESULT_FILES}
    if name not in files:
        raise not_found("result file", name)
    if job.status != "succeeded" or not job.result_dir:
        raise Conflict(f"job {job.id!r} is {job.status}; results exist once it succeeded")
    key = storage.result_key(job.result_dir, files[name])
    if not storage.exists(key):
        if name in TEXTURED_RESULT_FILES:
            raise NotFound(f"job {job.id!r} has no {name}: its scene has no texture on UVs")
        raise missing_result(job, name)
    return key


def result_glb_gz_key(storage: Storage, job: JobStored) -> str:
    """The storage key of ``result.glb`` gzipped (beside it, deleted with the job's files),
    written from it on first use: the file a 3D viewer fetches, about half the size."""
    from server.core.viewer_mesh import cached_gz

    key = result_key(storage, job, "result.glb")

    def read() -> bytes:
        try:
            with storage.open(key) as fh:
                return fh.read()
        except FileNotFoundError:
            raise missing_result(job, "result.glb") from None

    return cached_gz(storage, f"{key}.gz", read)


#: The result file the 3D views fetch (with the scene's ``mesh.glb``).
VIEWER_RESULT = "result.glb"


def result_response(storage: Storage, job: JobStored, name: str, accept_encoding: str):
    """The result file ``name`` (a key of ``RESULT_FILES`` or ``TEXTURED_RESULT_FILES``) of
    ``job`` as the HTTP answer ``GET /jobs/{id}/<name>`` and a share link's
    ``GET /shared/{token}/jobs/{id}/<name>`` send: streamed, named ``<job id>-<name>``, and
    ``result.glb`` gzipped for a client that accepts it."""
    from server.core.storage import RESULT_MEDIA_TYPES
    from server.core.viewer_mesh import accepts_gzip, gz_response

    key = result_key(storage, job, name)
    media_type = RESULT_MEDIA_TYPES["." + name.partition(".")[2]]
    filename = download_name(job.id, name)
    if name == VIEWER_RESULT and accepts_gzip(accept_encoding):
        # What the 3D viewers fetch: gzip halves it, cached beside the file.
        return gz_response(storage, result_glb_gz_key(storage, job), "gzip", media_type,
                           filename=filename)
    vary = {"Vary": "Accept-Encoding"} if name == VIEWER_RESULT else None
    try:
        # Streamed from the storage in chunks, never read whole into memory.
        return storage.response(key, media_type, filename=filename, headers=vary)
    except FileNotFoundError:
        raise missing_result(job, name) from None


def missing_result(job: JobStored, name: str) -> Gone:
    return Gone(f"the result file {name} of job {job.id!r} is missing from storage")


def queue_places(session: Session, settings: Settings) -> dict[str, Any]:
    """Per queued job: its ``server.jobs.estimate.Forecast`` (place, expected start, basis),
    with the running jobs' time left from their workers' clocks."""
    return queue_outlook(session, settings).forecasts


def queue_outlook(session: Session, settings: Settings):
    """``queue_places``'s forecasts and when each running or queued job ends
    (``server.jobs.estimate.Outlook``)."""
    import datetime as dt

    from server.core.db import utcnow
    from server.jobs.estimate import queue_outlook as outlook
    from server.jobs.progress import run_estimate

    now = utcnow()
    if now.tzinfo is None:
        now = now.replace(tzinfo=dt.timezone.utc)
    left: dict[str, float] = {}
    running = session.execute(select(Job, JobLosses.clock)
                              .outerjoin(JobLosses, JobLosses.job_id == Job.id)
                              .where(Job.status == "running")).all()
    for job, clock in running:
        n = job.category_count or len(job.prompts) or 1
        per = job.iterations or 1
        done = min(n * per, ((job.category_index or 1) - 1) * per + (job.iteration or 0))
        _, eta = run_estimate(job, clock, n, n * per, done, now)
        if eta is not None:
            left[job.id] = eta
    return outlook(session, len(live_workers(session, settings)), now, time_left=left)


def queue_public(forecast) -> dict[str, Any] | None:
    """A forecast as ``JobPublic.queue`` has it."""
    if forecast is None:
        return None
    return {"position": forecast.position, "ahead": forecast.ahead,
            "expected_start_at": forecast.expected_start_at,
            "estimated_seconds": round(forecast.estimate.seconds, 1), "basis": forecast.basis}
