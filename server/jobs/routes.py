"""``/jobs``: submit a stylisation, follow it, cancel it, download its results."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Query, Request, status
from fastapi.responses import FileResponse, Response

from server.core.deps import SessionDep, SettingsDep
from server.core.models import JobStatus
from server.core.storage import EXPORT_FORMATS, RESULT_FILES, RESULT_MESH, TEXTURED_RESULT_FILES
from server.core.text import JobIdPath, SceneIdQuery
from server.core.rows import MAX_OFFSET
from server.jobs import lifecycle
from server.jobs import service
from server.jobs.schemas import JobCreate, JobList, JobLosses, JobPublic, JobQueue

router = APIRouter()


@router.post("/jobs", response_model=JobPublic, status_code=status.HTTP_202_ACCEPTED, tags=["jobs"])
def create_job(
    body: JobCreate,
    settings: SettingsDep,
    session: SessionDep,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key", min_length=1,
                                                  max_length=255)] = None,
):
    """Queue a stylisation. A retry with the same `Idempotency-Key` returns the same job."""
    job, _ = service.submit_job(session, settings, body, idempotency_key)
    return JobPublic.from_stored(job)


@router.get("/jobs", response_model=JobList, tags=["jobs"])
def list_jobs(
    session: SessionDep,
    settings: SettingsDep,
    status_: Annotated[JobStatus | None, Query(alias="status")] = None,
    scene_id: SceneIdQuery = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
):
    items, total = service.list_jobs(session, limit, offset, status_, scene_id)
    places = (service.queue_places(session, settings)
              if any(j.status == "queued" for j in items) else {})
    return JobList(items=[_public(j, places) for j in items], total=total, limit=limit,
                   offset=offset)


def _public(job, places) -> JobPublic:
    queue = service.queue_public(places.get(job.id))
    return JobPublic.from_stored(job, queue=JobQueue(**queue) if queue else None)


@router.get("/jobs/{job_id}", response_model=JobPublic, tags=["jobs"])
def get_job(job_id: JobIdPath, session: SessionDep, settings: SettingsDep):
    """The job; a queued one also has its place in the queue and its expected start."""
    job = service.get_job(session, job_id)
    places = service.queue_places(session, settings) if job.status == "queued" else {}
    return _public(job, places)


@router.get("/jobs/{job_id}/losses", response_model=JobLosses, tags=["jobs"])
def get_losses(job_id: JobIdPath, session: SessionDep, response: Response):
    """The loss curve so far: per category, its iterations and the semantic, forbidden,
    regularisation and total loss at each (thinned to at most 500 points per category)."""
    response.headers["Cache-Control"] = "no-store"
    return service.get_losses(session, job_id)


@router.post("/jobs/{job_id}/cancel", response_model=JobPublic, tags=["jobs"],
             status_code=status.HTTP_202_ACCEPTED)
def cancel_job(job_id: JobIdPath, session: SessionDep):
    """A queued job is cancelled at once; a running one stops at its next iteration."""
    return JobPublic.from_stored(lifecycle.request_cancel(session, job_id))


MESH_DESCRIPTION = "The restyled mesh: `v x y z r g b` lines, the input's vertex order and faces."
TEXTURED_DESCRIPTION = ("A textured scan's result on its own UVs at its texture's resolution: the "
                        "input texture with the styled categories' colour change, every other "
                        "texel as it was (GLB; or OBJ + MTL + PNG, which name each other). 404 "
                        "for a scene without a texture on UVs.")
EXPORT_DESCRIPTION = ("The restyled mesh as {fmt}: vertex colours, the input's vertices (order, "
                      "frame and units) and faces.")


def _add_result_route(name: str) -> None:
    """``GET /jobs/{id}/<name>`` for one of the result files (``RESULT_FILES``)."""
    stem, _, suffix = name.partition(".")
    textured = name in TEXTURED_RESULT_FILES
    is_mesh = not textured and RESULT_FILES[name] == RESULT_MESH
    is_export = not textured and suffix in EXPORT_FORMATS
    # The routes' names (and so their OpenAPI operation ids) are result_obj, result_glb,
    # result_before, ..., result_texture_glb, ...
    route_name = (f"result_texture_{suffix}" if textured else f"result_{suffix}"
                  if is_mesh or is_export else f"result_{stem}")
    description = (TEXTURED_DESCRIPTION if textured else MESH_DESCRIPTION if is_mesh else
                   EXPORT_DESCRIPTION.format(fmt=suffix.upper()) if is_export else "")

    def download(job_id: JobIdPath, request: Request, session: SessionDep,
                 settings: SettingsDep) -> Response:
        # one pattern for every file a job gives: <job id>-result.obj, <job id>-before.png, ...
        return service.result_response(settings.storage, service.get_job(session, job_id), name,
                               request.headers.get("accept-encoding", ""))

    router.add_api_route(f"/jobs/{{job_id}}/{name}", download, methods=["GET"], name=route_name,
                         description=description, tags=["results"],
                         response_class=FileResponse)


for _name in [*RESULT_FILES, *TEXTURED_RESULT_FILES]:
    _add_result_route(_name)
