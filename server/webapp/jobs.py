"""The web app's job pages: the list, one job with its 3D view, its progress (polled by the
pages) and the cancel button. The result files and the 3D views' meshes are the JSON API's
(``GET /jobs/{id}/<name>``, ``GET /scenes/{id}/mesh.glb``, ``GET /jobs/{id}/result.glb``), which
the pages link to and the session cookie authorises."""
from __future__ import annotations

import json
import uuid
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response

from lasst.output_files import AFTER_IMAGE, BEFORE_IMAGE
from lasst.report import REPORT_FILE

from server.core import auth
from server.core.deps import AccessDep, SessionDep, SettingsDep
from server.core.errors import ServiceError
from server.core.models import TERMINAL_STATUSES
from server.core.schemas import JobStored
from server.core.settings import Settings
from server.core.storage import RESULT_FILES, TEXTURED_RESULT_FILES
from server.jobs import lifecycle
from server.jobs import service as jobs
from server.jobs.job_settings import DEFAULTS, SERVER_OWNED_SETTINGS
from server.scenes import service as scenes
from server.webapp import presenters
from server.webapp.pages import button, errors_as_page, field, page

router = APIRouter()

DOWNLOADS = {  # the API's name of a result file (a key of RESULT_FILES) -> the job page's words
    "result.obj": "Restyled mesh (OBJ, vertex colours)",
    "result.glb": "Restyled mesh (GLB, for Blender, Unity or a web viewer)",
    "result.ply": "Restyled mesh (PLY, vertex colours)",
    BEFORE_IMAGE: "Before (PNG)",
    AFTER_IMAGE: "After (PNG)",
    REPORT_FILE: "Run report (JSON)",
}
TEXTURED_DOWNLOADS = {  # offered when the job's scene has a texture on UVs
    "texture.glb": "Styled texture on the scan's UVs (GLB, full texture detail)",
    "texture.obj": "Styled texture (OBJ, with the MTL and PNG below)",
    "texture.mtl": "Styled texture's material (MTL)",
    "texture.png": "Styled texture (PNG, the input texture's size)",
}


@router.get("/jobs", response_class=HTMLResponse)
def jobs_page(request: Request, access: AccessDep, session: SessionDep,
              settings: SettingsDep) -> Response:
    rows, total = jobs.list_jobs(session, 200, 0)
    places = jobs.queue_places(session, settings) if any(j.status == "queued" for j in rows) else {}
    known = {}
    for j in rows:
        if j.scene_id not in known:
            try:
                known[j.scene_id] = scenes.get_scene(session, j.scene_id)
            except ServiceError:
                pass
    cells = jobs.experiment_cells(session, [j.id for j in rows])
    listed = []
    for j in rows:
        row = presenters.job_row(j, known, places.get(j.id))
        row["cells"] = cells.get(j.id, [])
        listed.append(row)
    return page(request, "jobs.html", access, title="Jobs", total=total, jobs=listed,
                show_experiments=bool(cells))


@router.get("/jobs/progress.json")
def jobs_progress(access: AccessDep, session: SessionDep, settings: SettingsDep,
                  ids: str = "") -> JSONResponse:
    """Progress of the given jobs (comma-separated ids, at most 200), polled by the pages."""
    out = []
    places = None
    for job_id in [i for i in ids.split(",") if i][:200]:
        try:
            job = jobs.get_job(session, job_id)
            if job.status == "queued" and places is None:
                places = jobs.queue_places(session, settings)
            out.append(presenters.progress(job, clock=jobs.get_run_clock(session, job.id),
                                           forecast=(places or {}).get(job.id)))
        except ServiceError:
            out.append({"id": job_id, "missing": True})
    return JSONResponse({"jobs": out}, headers={"Cache-Control": "no-store"})


def _report(settings: Settings, job: JobStored) -> dict[str, Any] | None:
    """A succeeded job's ``report.json``, parsed (None when it cannot be read)."""
    try:
        with settings.storage.open(jobs.result_key(settings.storage, job, REPORT_FILE)) as fh:
            return json.load(fh)
    except (ServiceError, FileNotFoundError, ValueError):
        return None


def _stored(settings: Settings, job: JobStored, name: str) -> bool:
    """Whether the succeeded job's result holds the file ``name`` (as the run wrote it)."""
    return settings.storage.exists(settings.storage.result_key(job.result_dir, name))


@router.get("/jobs/{job_id}", response_class=HTMLResponse)
def job_page(job_id: str, request: Request, access: AccessDep, settings: SettingsDep,
             session: SessionDep) -> Response:
    with errors_as_page(access):
        job = jobs.get_job(session, job_id)
        scene = scenes.get_scene(session, job.scene_id)
    report = None
    downloads = []
    if job.status == "succeeded":
        report = _report(settings, job)
        downloads = [{"name": n, "label": label, "url": f"/jobs/{job.id}/{n}",
                      "filename": jobs.download_name(job.id, n)}
                     for n, label in DOWNLOADS.items() if n in RESULT_FILES]
        downloads += [{"name": n, "label": label, "url": f"/jobs/{job.id}/{n}",
                       "filename": jobs.download_name(job.id, n)}
                      for n, label in TEXTURED_DOWNLOADS.items()
                      if _stored(settings, job, TEXTURED_RESULT_FILES[n])]
    config = {"job": job.id, "mesh": f"/scenes/{scene.id}/mesh.glb",
              "result": f"/jobs/{job.id}/result.glb" if job.status == "succeeded" else None,
              "progress": f"/app/jobs/progress.json?ids={job.id}",
              "losses": f"/jobs/{job.id}/losses", "restyled": restyled_ids(job),
              "texture": next((d["url"] for d in downloads if d["name"] == "texture.glb"), None)}
    places = jobs.queue_places(session, settings) if job.status == "queued" else {}
    row = presenters.job_row(job, {scene.id: scene})
    row["progress"] = presenters.progress(job, clock=jobs.get_run_clock(session, job.id),
                                          forecast=places.get(job.id))
    return page(request, "job.html", access, title=f"Job {job.id[:8]}", job=row, raw=job,
                scene=presenters.scene_row(scene), report=presenters.report_rows(report),
                settings_rows=presenters.settings_rows(job), downloads=downloads, config=config,
                clip_score=job.clip_score, again=run_again_form(job),
                legend=presenters.legend(scene.categories),
                idempotency_key=str(uuid.uuid4()))


def restyled_ids(job: JobStored) -> list[int]:
    """The NYU40 ids of the categories the job restyles (its prompts' keys)."""
    from lasst.categories import resolve_category

    out = []
    for name in job.prompts:
        try:
            out.append(resolve_category(name).id)
        except ValueError:
            continue
    return out


#: Settings the new-job form has fields for, or that no job sets.
FORM_FIELDS = frozenset({"sampling", "mask", "regularization", "iterations", "seed", "forbidden",
                         *SERVER_OWNED_SETTINGS})


def run_again_form(job: JobStored) -> dict[str, Any] | None:
    """The new-job form's values that run a finished or cancelled job again: its prompts, its
    method, iterations and seed, and every other setting it changed from lasst's defaults."""
    if job.status not in TERMINAL_STATUSES:
        return None
    options = []
    for name, value in sorted(job.settings.items()):
        if name in FORM_FIELDS or name not in DEFAULTS or _same(value, DEFAULTS[name]):
            continue
        options.append(f"{name} = {json.dumps(value)}")
    form: dict[str, Any] = {
        "rows": [{"category": c, "prompt": p} for c, p in job.prompts.items()],
        "iterations": job.settings.get("iterations", ""), "seed": job.settings.get("seed", ""),
        "options": "\n".join(options)}
    for ch in presenters.method_choices():
        form[ch.name] = job.settings.get(ch.name, ch.default)
    form["choices"] = presenters.method_choices()
    form["forbidden_changed"] = not _same(job.settings.get("forbidden"), DEFAULTS["forbidden"])
    return form


def _same(a: Any, b: Any) -> bool:
    norm = (lambda v: list(v) if isinstance(v, (list, tuple)) else v)
    return norm(a) == norm(b)


@router.post("/jobs/{job_id}/cancel")
async def cancel_job(job_id: str, request: Request, access: AccessDep,
                     session: SessionDep) -> Response:
    back = auth.safe_next(field(await request.form(), "back") or f"/app/jobs/{job_id}")
    return await button(access, lambda _: back, lifecycle.request_cancel, session, job_id)

