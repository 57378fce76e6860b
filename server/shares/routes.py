"""``/shares`` (signed in: make, list and revoke links) and ``/shared/{token}`` (no sign-in: what
a live link opens, read-only: its job's or experiment's state, loss curves, result files and
scene meshes). The second router answers only ``GET``: nothing a link opens can change anything.
"""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request, status
from fastapi.responses import FileResponse, Response

from server.core.deps import SessionDep, SettingsDep
from server.core.models import Share
from server.core.storage import RESULT_FILES, TEXTURED_RESULT_FILES
from server.core.text import ExperimentIdPath, JobIdPath, SceneIdPath, ShareIdPath
from server.core.viewer_mesh import GLB_MEDIA_TYPE, gz_response
from server.experiments import service as experiments
from server.experiments.schemas import ExperimentPublic
from server.jobs import service as jobs
from server.jobs.schemas import JobLosses, JobPublic
from server.scenes import service as scenes
from server.shares import service
from server.shares.schemas import ShareCreate, ShareCreated, ShareKind, ShareList, SharePublic, SharedView

router = APIRouter(tags=["shares"])
shared_router = APIRouter(tags=["shared"])


@router.post("/shares", response_model=ShareCreated, status_code=status.HTTP_201_CREATED,
             summary="Make a read-only link to a job or an experiment")
def create_share(body: ShareCreate, session: SessionDep):
    """The link (`url`) opens the job's or experiment's page without signing in, until it is
    revoked or expires; its `token` is in this answer only (the server keeps its hash)."""
    return service.create_share(session, body)


@router.get("/shares", response_model=ShareList, summary="List share links")
def list_shares(session: SessionDep, kind: ShareKind | None = None,
                target_id: Annotated[str | None, Query(max_length=64)] = None):
    """Newest first; with `kind` and `target_id`, the links of one job or experiment. The
    tokens are not listed (they are not kept)."""
    return ShareList(items=service.list_shares(session, kind, target_id))


@router.post("/shares/{share_id}/revoke", response_model=SharePublic,
             summary="Revoke a share link: it opens nothing from now on")
def revoke_share(share_id: ShareIdPath, session: SessionDep):
    return service.revoke_share(session, share_id)


TokenPath = Annotated[str, Path(max_length=service.MAX_TOKEN,
                                description="the link's token (from `POST /shares`)")]


def open_link(token: TokenPath, request: Request, session: SessionDep,
              settings: SettingsDep) -> Share:
    """The live link of the path's token (404 otherwise; 429 while this client is throttled)."""
    return service.open_share(session, settings, token,
                              request.client.host if request.client else None)


LinkDep = Annotated[Share, Depends(open_link)]


def _uncached(resp: Response) -> Response:
    # Never from a browser's cache: once the link is revoked or expired, a file it opened is
    # asked of the server again, which answers 404.
    resp.headers["Cache-Control"] = "no-store"
    return resp


@shared_router.get("/shared/{token}", response_model=SharedView,
                   summary="What a share link opens: its job or experiment, jobs and scenes")
def shared(link: LinkDep, session: SessionDep):
    return service.shared_view(session, link)


@shared_router.get("/shared/{token}/jobs/{job_id}", response_model=JobPublic,
                   summary="A job the link opens")
def shared_job(token: TokenPath, job_id: JobIdPath, link: LinkDep, session: SessionDep,
               response: Response):
    """The job as `GET /jobs/{id}` has it, without its queue forecast; its `results` are the
    link's own addresses."""
    response.headers["Cache-Control"] = "no-store"
    job = service.shared_job(session, link, job_id)
    out = JobPublic.from_stored(job)
    if out.results is not None:
        out.results = {name: f"/shared/{token}/jobs/{job.id}/{name}" for name in out.results}
    return out


@shared_router.get("/shared/{token}/jobs/{job_id}/losses", response_model=JobLosses,
                   summary="The loss curve of a job the link opens")
def shared_losses(job_id: JobIdPath, link: LinkDep, session: SessionDep, response: Response):
    response.headers["Cache-Control"] = "no-store"
    return jobs.get_losses(session, service.shared_job(session, link, job_id).id)


@shared_router.get("/shared/{token}/scenes/{scene_id}/mesh.glb", response_class=Response,
                   summary="The mesh of a scene one of the link's jobs runs on (GLB)",
                   responses={200: {"content": {GLB_MEDIA_TYPE: {}}}})
def shared_mesh(scene_id: SceneIdPath, link: LinkDep, request: Request, session: SessionDep,
                settings: SettingsDep) -> Response:
    key = scenes.scene_mesh_key(session, settings.storage,
                                service.shared_scene(session, link, scene_id))
    return _uncached(gz_response(settings.storage, key, request.headers.get("accept-encoding", ""),
                                 GLB_MEDIA_TYPE))


@shared_router.get("/shared/{token}/experiments/{experiment_id}",
                   response_model=ExperimentPublic, summary="The experiment the link opens")
def shared_experiment(experiment_id: ExperimentIdPath, link: LinkDep, session: SessionDep,
                      response: Response):
    """As `GET /experiments/{id}` has it, without the links to the signed-in API."""
    response.headers["Cache-Control"] = "no-store"
    view = experiments.experiment_view(
        session, service.shared_experiment(session, link, experiment_id))
    return ExperimentPublic(**{**view, "links": {}})


def _add_result_route(name: str) -> None:
    def download(job_id: JobIdPath, link: LinkDep, request: Request, session: SessionDep,
                 settings: SettingsDep) -> Response:
        job = service.shared_job(session, link, job_id)
        return _uncached(jobs.result_response(settings.storage, job, name,
                                              request.headers.get("accept-encoding", "")))

    shared_router.add_api_route(
        f"/shared/{{token}}/jobs/{{job_id}}/{name}", download, methods=["GET"],
        name=f"shared_{name.replace('.', '_')}", response_class=FileResponse,
        summary=f"The {name} of a job the link opens (as `GET /jobs/{{id}}/{name}`)")


for _name in [*RESULT_FILES, *TEXTURED_RESULT_FILES]:
    _add_result_route(_name)
