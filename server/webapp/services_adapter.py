"""The web app's only door into the service: every import of a room's or the core's services lives
here, and each function is one call of the same service function the JSON API's route makes.

* scenes: ``server.scenes.uploads.receive_multipart`` (the streamed, size-capped upload) and
  ``server.scenes.service.create_scene_from_upload`` (what ``POST /scenes`` calls once the body
  is staged), ``list_scenes``, ``get_scene``;
  ``server.core.scene_files.load_scene_for_job`` (mask "gt", for the 3D view);
* jobs: ``server.jobs.service.submit_job`` (``POST /jobs``: create + send), ``list_jobs``,
  ``get_job``, ``result_key``; ``server.core.lifecycle.request_cancel``
  (``POST /jobs/{id}/cancel``); ``server.jobs.schemas.JobCreate`` (the request body);
* ``server.core``: ``deps`` (``SessionDep``, ``SettingsDep``), ``errors.ServiceError``,
  ``storage.RESULT_FILES`` and ``RESULT_MEDIA_TYPES``, ``settings.Settings``; files are read
  through the storage's verbs (``size``, ``open``, ``local_copy``, ``response``), so the web app
  serves from the local data directory and from an object store alike.

The web app imports two rooms' services, so it sits above the rooms (``tests/test_import_layers``):
a front end over them, included by the composition root.
"""
from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any, Callable, Iterator

from fastapi.concurrency import run_in_threadpool
from starlette.requests import Request

from server.core import lifecycle
from server.core.deps import SessionDep, SettingsDep  # noqa: F401 - re-exported for the routes
from server.core.errors import Gone, Invalid, ServiceError
from server.core.scene_files import load_scene_for_job
from server.core.schemas import JobStored, SceneStored
from server.core.settings import Settings, get_settings  # noqa: F401 - re-exported
from server.core.storage import RESULT_FILES, RESULT_MEDIA_TYPES
from server.jobs import service as jobs
from server.jobs.schemas import JobCreate
from server.scenes import service as scenes
from server.scenes.uploads import receive_multipart

__all__ = [
    "RESULT_FILES", "RESULT_MEDIA_TYPES", "JobStored", "SceneStored", "ServiceError", "SessionDep", "Settings",
    "SettingsDep", "api_token", "cancel_job", "get_job", "get_scene", "get_settings",
    "job_request", "list_jobs", "list_scenes", "load_scene", "read_report", "result_local_copy",
    "result_response", "scene_mesh_size", "submit_job", "upload_scene",
]

#: The form's own fields besides the upload's: its CSRF token, and where the labels come from
#: (``file``, or ``auto``: the upload's ``labels=auto``).
CSRF_FIELD = "csrf_token"
LABELS_SOURCE_FIELD = "labels_source"


def api_token(settings: Settings) -> str:
    """The service's bearer token (the secret the sign-in compares against)."""
    return settings.resolve_api_token(create=True)


# --- scenes --------------------------------------------------------------------------------------
async def upload_scene(request: Request, session, settings: Settings,
                       check_fields: Callable[[dict[str, str]], None] | None = None) -> SceneStored:
    """Stream a multipart upload to disk and create the scene exactly as ``POST /scenes`` does.

    ``check_fields(fields)`` runs on the parsed text fields before anything is created (the
    form's CSRF check); whatever it raises is raised with the staged files removed.
    """
    storage = settings.storage
    staged = await receive_multipart(
        request, storage.new_staging_dir, settings.max_upload_bytes,
        file_fields=set(scenes.UPLOAD_FILES),
        text_fields=set(scenes.UPLOAD_FIELDS) | {CSRF_FIELD, LABELS_SOURCE_FIELD},
    )
    try:
        if check_fields is not None:
            check_fields(staged.fields)
        staged.fields.pop(CSRF_FIELD, None)
        source = staged.fields.pop(LABELS_SOURCE_FIELD, "file")
        for name, f in list(staged.files.items()):
            if name != "mesh" and f.size == 0 and not f.filename:
                del staged.files[name]  # a file input left empty, as a plain form sends it
        if source == scenes.AUTO_LABELS:
            staged.fields["labels"] = scenes.AUTO_LABELS
        elif source != "file":
            raise Invalid(f"labels come from a file or 'auto', got {source[:40]!r}")
        return await run_in_threadpool(scenes.create_scene_from_upload, session, storage, staged)
    finally:
        staged.cleanup()


def list_scenes(session, limit: int = 500, offset: int = 0) -> tuple[list[SceneStored], int]:
    return scenes.list_scenes(session, limit, offset, None)


def get_scene(session, scene_id: str) -> SceneStored:
    return scenes.get_scene(session, scene_id)


def load_scene(settings: Settings, scene: SceneStored):
    """The scene's ``lasst.scene.Scene`` (ground-truth labels), loaded as a job loads it."""
    return load_scene_for_job(settings.storage, scene, "gt")


def scene_mesh_size(settings: Settings, scene: SceneStored) -> int:
    """The stored mesh's size in bytes (with the scene's id, what the 3D view's cache keys on)."""
    try:
        return settings.storage.size(scene.mesh_path)
    except FileNotFoundError:
        raise Gone(f"the files of scene {scene.id!r} are missing from storage") from None


# --- jobs ----------------------------------------------------------------------------------------
def job_request(values: dict[str, Any]) -> JobCreate:
    """The ``POST /jobs`` body; pydantic's ValidationError (a ValueError) for a bad one."""
    return JobCreate(**values)


def submit_job(session, settings: Settings, body: JobCreate,
               idempotency_key: str | None) -> JobStored:
    job, _created = jobs.submit_job(session, settings, body, idempotency_key)
    return job


def list_jobs(session, limit: int = 200, offset: int = 0,
              scene_id: str | None = None) -> tuple[list[JobStored], int]:
    return jobs.list_jobs(session, limit, offset, None, scene_id)


def get_job(session, job_id: str) -> JobStored:
    return jobs.get_job(session, job_id)


def cancel_job(session, job_id: str) -> JobStored:
    return lifecycle.request_cancel(session, job_id)


def read_report(settings: Settings, job: JobStored) -> dict[str, Any]:
    """A succeeded job's ``report.json``, parsed; the ``ServiceError`` of ``GET /jobs/{id}/report.json``
    otherwise."""
    key = jobs.result_key(settings.storage, job, "report.json")
    try:
        with settings.storage.open(key) as fh:
            return json.load(fh)
    except FileNotFoundError:
        raise jobs.missing_result(job, "report.json") from None


@contextlib.contextmanager
def result_local_copy(settings: Settings, job: JobStored, name: str) -> Iterator[Path]:
    """``with result_local_copy(settings, job, "result.obj") as path``: one result file as a
    local path (for lasst's readers); ``ServiceError`` as ``GET /jobs/{id}/<name>`` says."""
    key = jobs.result_key(settings.storage, job, name)
    with contextlib.ExitStack() as stack:
        try:
            path = stack.enter_context(settings.storage.local_copy(key))
        except FileNotFoundError:
            raise jobs.missing_result(job, name) from None
        yield path


def result_response(settings: Settings, job: JobStored, name: str, filename: str | None = None,
                    headers: dict[str, str] | None = None):
    """An HTTP response streaming one result file from storage, as ``GET /jobs/{id}/<name>``."""
    key = jobs.result_key(settings.storage, job, name)
    media_type = RESULT_MEDIA_TYPES[Path(name).suffix]
    try:
        return settings.storage.response(key, media_type, filename=filename, headers=headers)
    except FileNotFoundError:
        raise jobs.missing_result(job, name) from None


def max_iterations(settings: Settings) -> int:
    return settings.max_iterations


# --- experiments and studies ---------------------------------------------------------------------
# The same service calls as ``/experiments`` (server.experiments.routes) and the study room's
# ``/studies`` and ``POST /experiments/{id}/study`` (study_app.routes).
__all__ += [
    "cancel_experiment", "study_choices_csv", "experiment_runs_csv", "experiment_tables",
    "experiment_table2_csv", "experiment_table2_png", "experiment_view", "get_study",
    "list_experiments", "list_studies", "study_detail", "study_from_experiment",
    "study_participants_csv", "study_results", "study_results_csv", "study_results_png",
]


def list_experiments(session, limit: int = 100, offset: int = 0) -> tuple[list[dict[str, Any]], int]:
    """``GET /experiments``: each experiment's view (counts, progress, cells)."""
    from server.experiments import service as experiments

    rows, total = experiments.list_experiments(session, limit, offset)
    return [experiments.experiment_view(session, e) for e in rows], total


def experiment_view(session, experiment_id: str) -> dict[str, Any]:
    """``GET /experiments/{id}``."""
    from server.experiments import service as experiments

    return experiments.experiment_view(session, experiments.get_experiment(session, experiment_id))


def cancel_experiment(session, experiment_id: str) -> dict[str, Any]:
    """``POST /experiments/{id}/cancel``."""
    from server.experiments import service as experiments

    exp = experiments.cancel_experiment(session, experiments.get_experiment(session, experiment_id))
    return experiments.experiment_view(session, exp)


def experiment_tables(session, settings: Settings, experiment_id: str):
    """(experiment, Table 2 rows, job records, table2.json) as the table routes compute them."""
    from server.experiments import service as experiments

    exp = experiments.get_experiment(session, experiment_id)
    rows, records, body = experiments.tables(session, settings.storage, exp)
    return exp, rows, records, body


def experiment_table2_csv(rows: list[dict[str, Any]]) -> str:
    from server.experiments import service as experiments

    return experiments.table2_csv(rows)


def experiment_runs_csv(records) -> str:
    from server.experiments import service as experiments

    return experiments.runs_csv(records)


def experiment_table2_png(rows: list[dict[str, Any]], name: str) -> bytes:
    """``GET /experiments/{id}/table2.png`` (409 while no job has succeeded)."""
    from server.experiments import service as experiments

    return experiments.table2_png(rows, name)


def study_from_experiment(session, settings: Settings, experiment_id: str,
                          values: dict[str, Any] | None = None):
    """``POST /experiments/{id}/study``: (study, pairs added, created)."""
    from study_app.schemas import ExperimentStudyCreate
    from study_app.services import experiment_study

    return experiment_study.study_from_experiment(session, settings.storage, experiment_id,
                                                  ExperimentStudyCreate(**(values or {})))


def list_studies(session) -> list[dict[str, Any]]:
    """``GET /studies``, each with its detail (pairs, participants, choices)."""
    from sqlalchemy import select

    from study_app.models import Study
    from study_app.services import studies

    rows = session.scalars(select(Study).order_by(Study.created_at)).all()
    return [studies.study_detail(session, s) for s in rows]


def get_study(session, study_id: str):
    from study_app.services import studies

    return studies.get_study(session, study_id)


def study_detail(session, study) -> dict[str, Any]:
    """``GET /studies/{id}``."""
    from study_app.services import studies

    return studies.study_detail(session, study)


def study_results(session, study) -> dict[str, Any]:
    """``GET /studies/{id}/results`` (Table 1, the study's own exclusion setting)."""
    from study_app.services import results

    return results.results(session, study)


def study_results_csv(res: dict[str, Any]) -> str:
    from study_app.services import results

    return results.results_csv(res)


def study_results_png(res: dict[str, Any]) -> bytes:
    from study_app.services import results

    return results.results_png(res)


def study_choices_csv(session, study) -> str:
    """``GET /studies/{id}/choices.csv``."""
    from study_app.services import results

    return results.choices_csv(session, study)


def study_participants_csv(session, study) -> str:
    """``GET /studies/{id}/participants.csv``."""
    from study_app.services import results

    return results.participants_csv(session, study)
