"""The deletes that cross domains: ``DELETE /jobs/{id}``, ``DELETE /scenes/{id}``,
``DELETE /experiments/{id}`` (each guarded by the app's one dependency, as its domain's
routes are)."""
from __future__ import annotations

from fastapi import APIRouter, Response, status

from server.core.deps import SessionDep, SettingsDep
from server.core.text import JobIdPath, ResultIdPath, SceneIdPath
from server.deletion import cascade as deletes

router = APIRouter()


@router.delete("/scenes/{scene_id}", status_code=status.HTTP_204_NO_CONTENT, tags=["scenes"],
               response_class=Response)
def delete_scene(scene_id: SceneIdPath, session: SessionDep, settings: SettingsDep,
                 cascade: bool = False) -> Response:
    """Delete a scene and its files. Refused (409) while jobs use it, unless `cascade=true`,
    which deletes those jobs too (a queued or running one is cancelled first). A scene that a
    study shows is refused (409: delete the study first). An unknown or already deleted scene
    also answers 204."""
    deletes.delete_scene(session, settings.storage, scene_id, cascade)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.delete("/jobs/{job_id}", status_code=status.HTTP_204_NO_CONTENT, tags=["jobs"],
               response_class=Response)
def delete_job(job_id: JobIdPath, session: SessionDep, settings: SettingsDep) -> Response:
    """Delete a job and its result files; a queued or running job is cancelled first. A job that
    a study shows is refused (409: delete the study first). Deleting an unknown or already deleted
    job also answers 204."""
    deletes.delete_job(session, settings.storage, job_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.delete("/experiments/{experiment_id}", status_code=status.HTTP_204_NO_CONTENT,
               tags=["experiments"], response_class=Response,
               summary="Delete an experiment with its jobs and their files",
               responses={409: {"description": "a study shows one of its jobs"}})
def delete_experiment(experiment_id: str, session: SessionDep, settings: SettingsDep) -> Response:
    """Its queued and running jobs are stopped; the jobs it created go with it, rows and files,
    except one another experiment also holds (that one stays with it) and one it reused (it was
    there before). A study that shows one of its jobs refuses the delete (409 naming the
    study) and nothing changes. Deleting one that does not exist is not an error (204)."""
    deletes.delete_experiment(session, settings.storage, experiment_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.delete("/results/{result_id}", status_code=status.HTTP_204_NO_CONTENT, tags=["results"],
               response_class=Response)
def delete_result(result_id: ResultIdPath, session: SessionDep,
                  settings: SettingsDep) -> Response:
    """Delete a result made elsewhere and its files. Refused (409) while a study shows it
    (delete the study first). An unknown or already deleted result also answers 204."""
    deletes.delete_result(session, settings.storage, result_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
