"""The web app's only door into the job service: every import of ``server`` lives here.

The pages call the same service functions as the JSON API (``POST /scenes``, ``POST /jobs``,
cancel, result files), so a form and a ``curl`` call can never behave differently. When the
service's modules move, only the imports and the few calls below change.

What it uses of the service today:

* ``server.services``: ``create_scene`` (+ ``UploadedFile``), ``list_scenes``, ``get_scene``,
  ``load_scene_for_job`` (mask "gt", for the 3D view), ``submit_job`` (what ``POST /jobs``
  calls: create + enqueue), ``list_jobs``, ``get_job``, ``request_cancel``, ``result_file``,
  ``ServiceError``;
* ``server.uploads.receive_multipart`` (the streamed, size-capped upload of ``POST /scenes``);
* ``server.schemas``: ``JobCreate``, ``SceneCreate``, ``JobStored``, ``SceneStored``,
  ``RESULT_FILES``; ``server.deps``: ``SessionDep``, ``SettingsDep``;
  ``server.settings``: ``Settings``, ``get_settings`` (API token, data dir, limits).

``upload_scene`` repeats the few lines of the ``POST /scenes`` route that turn the staged
upload into ``create_scene``'s arguments; once the scenes service takes a staged upload itself,
call that instead.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from starlette.requests import Request

from server import services as _services
from server.deps import SessionDep, SettingsDep  # noqa: F401 - re-exported for the routes
from server.schemas import RESULT_FILES, JobCreate, JobStored, SceneCreate, SceneStored
from server.services import ServiceError
from server.settings import Settings, get_settings
from server.uploads import receive_multipart

__all__ = [
    "RESULT_FILES", "JobStored", "SceneStored", "ServiceError", "SessionDep", "Settings",
    "SettingsDep", "api_token", "cancel_job", "get_job", "get_scene", "get_settings",
    "job_request", "list_jobs", "list_scenes", "load_scene", "result_file", "submit_job",
    "upload_scene",
]

UPLOAD_FILE_FIELDS = {"mesh", "labels", "predicted_labels"}
UPLOAD_TEXT_FIELDS = {"dataset", "name", "csrf_token"}


def api_token(settings: Settings) -> str:
    """The service's bearer token (the secret the sign-in compares against)."""
    return settings.resolve_api_token(create=True)


# --- scenes --------------------------------------------------------------------------------------
async def upload_scene(request: Request, session, settings: Settings, check_fields=None) -> SceneStored:
    """Stream a multipart upload to disk and create the scene exactly as ``POST /scenes`` does.

    ``check_fields(fields)`` runs on the parsed text fields before anything is created (the
    form's CSRF check); whatever it raises is raised with the staged files removed.
    """
    from fastapi.concurrency import run_in_threadpool

    staged = await receive_multipart(
        request, settings.uploads_dir, settings.max_upload_bytes,
        file_fields=UPLOAD_FILE_FIELDS, text_fields=UPLOAD_TEXT_FIELDS,
    )
    try:
        if check_fields is not None:
            check_fields(staged.fields)
        if "mesh" not in staged.files:
            raise ServiceError(422, "choose a mesh file (PLY or OBJ) to upload")
        try:
            meta = SceneCreate(dataset=staged.fields.get("dataset", "other") or "other",
                               name=staged.fields.get("name", ""))
        except ValueError as exc:
            raise ServiceError(
                422, "dataset must be one of scannet, scenenn, other; name at most 255 characters"
            ) from exc

        def file(name: str):
            f = staged.files.get(name)
            return None if f is None else _services.UploadedFile(path=f.path, filename=f.filename,
                                                                  head=f.head)

        return await run_in_threadpool(
            _services.create_scene, session, settings, meta, staged.dir,
            file("mesh"), file("labels"), file("predicted_labels"),
        )
    finally:
        staged.cleanup()


def list_scenes(session, limit: int = 500, offset: int = 0) -> tuple[list[SceneStored], int]:
    return _services.list_scenes(session, limit, offset, None)


def get_scene(session, scene_id: str) -> SceneStored:
    return _services.get_scene(session, scene_id)


def load_scene(settings: Settings, scene: SceneStored):
    """The scene's ``lasst.scene.Scene`` (ground-truth labels), loaded as a job loads it."""
    return _services.load_scene_for_job(settings, scene, "gt")


def scene_mesh_path(settings: Settings, scene: SceneStored) -> Path:
    return settings.data_dir / scene.mesh_path


# --- jobs ----------------------------------------------------------------------------------------
def job_request(values: dict[str, Any]) -> JobCreate:
    """The ``POST /jobs`` body; pydantic's ValidationError (a ValueError) for a bad one."""
    return JobCreate(**values)


def submit_job(session, settings: Settings, body: JobCreate,
               idempotency_key: str | None) -> JobStored:
    job, _created = _services.submit_job(session, settings, body, idempotency_key)
    return job


def list_jobs(session, limit: int = 200, offset: int = 0,
              scene_id: str | None = None) -> tuple[list[JobStored], int]:
    return _services.list_jobs(session, limit, offset, None, scene_id)


def get_job(session, job_id: str) -> JobStored:
    return _services.get_job(session, job_id)


def cancel_job(session, job_id: str) -> JobStored:
    return _services.request_cancel(session, job_id)


def result_file(settings: Settings, job: JobStored, name: str) -> Path:
    return _services.result_file(settings, job, name)


def max_iterations(settings: Settings) -> int:
    return settings.max_iterations
