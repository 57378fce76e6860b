"""``/experiments``: create one (its jobs are queued), follow it, cancel it, delete it, download
Table 2.

``POST /experiments/{id}/study`` (a study whose comparisons are the variants against the base)
is the study domain's route: it creates a study, which only that domain does.
"""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Query, status
from fastapi.responses import JSONResponse, Response

from server.core.deps import SessionDep, SettingsDep
from server.core.text import ExperimentIdPath
from server.core.rows import MAX_OFFSET
from server.experiments import service, tables
from server.experiments.schemas import ExperimentCreate, ExperimentList, ExperimentPublic
from server.jobs import service as jobs_service

router = APIRouter(tags=["experiments"])


def _public(session, settings, experiment, outlook=None) -> ExperimentPublic:
    """The experiment with its time left from the service's queue (``outlook``, read once for a
    listing)."""
    outlook = outlook or jobs_service.queue_outlook(session, settings)
    return ExperimentPublic(**service.experiment_view(session, experiment, outlook))


@router.post("/experiments", response_model=ExperimentPublic,
             status_code=status.HTTP_202_ACCEPTED,
             summary="Run an ablation matrix: runs x variants x seeds, expanded into jobs")
def create_experiment(
    body: ExperimentCreate,
    settings: SettingsDep,
    session: SessionDep,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key", min_length=1,
                                                  max_length=255)] = None,
):
    """Every job is recorded with its run, variant and seed; a job whose scene, prompts, full
    settings and CLIP model equal an existing succeeded job's is that job (reused). A retry
    with the same `Idempotency-Key` returns the same experiment. Any bad input is one 422
    sentence and creates nothing."""
    experiment, _ = service.create_experiment(session, settings, body, idempotency_key)
    return _public(session, settings, experiment)


@router.get("/experiments", response_model=ExperimentList, summary="List experiments")
def list_experiments(
    session: SessionDep,
    settings: SettingsDep,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
):
    items, total = service.list_experiments(session, limit, offset)
    outlook = jobs_service.queue_outlook(session, settings)
    return ExperimentList(items=[_public(session, settings, e, outlook) for e in items],
                          total=total, limit=limit, offset=offset)


@router.get("/experiments/{experiment_id}", response_model=ExperimentPublic,
            summary="An experiment: jobs per status, per-variant progress, ETA, failures")
def get_experiment(experiment_id: ExperimentIdPath, session: SessionDep, settings: SettingsDep):
    return _public(session, settings, service.get_experiment(session, experiment_id))


@router.post("/experiments/{experiment_id}/cancel", response_model=ExperimentPublic,
             status_code=status.HTTP_202_ACCEPTED, summary="Cancel an experiment's jobs")
def cancel_experiment(experiment_id: ExperimentIdPath, session: SessionDep,
                      settings: SettingsDep):
    """Queued jobs are cancelled at once, running ones stop at their next iteration; finished
    jobs (reused ones too) stay."""
    experiment = service.cancel_experiment(session, service.get_experiment(session, experiment_id))
    return _public(session, settings, experiment)


def _tables(session, settings, experiment_id: str):
    """The experiment and its tables (computed once per change of its jobs)."""
    experiment = service.get_experiment(session, experiment_id)
    return experiment, tables.tables(session, settings.storage, experiment)


def _csv(text: str, filename: str) -> Response:
    return Response(text, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})


@router.get("/experiments/{experiment_id}/table2.csv", response_class=Response,
            summary="Table 2: one row per variant and dataset, from the jobs' reports")
def table2_csv(experiment_id: ExperimentIdPath, session: SessionDep, settings: SettingsDep) -> Response:
    experiment, found = _tables(session, settings, experiment_id)
    return _csv(tables.table2_csv(found.rows), f"experiment-{experiment.id}-table2.csv")


@router.get("/experiments/{experiment_id}/table2.json",
            summary="Table 2 as JSON, with the skipped cells and the failed jobs")
def table2_json(experiment_id: ExperimentIdPath, session: SessionDep, settings: SettingsDep) -> JSONResponse:
    return JSONResponse(_tables(session, settings, experiment_id)[1].body)


@router.get("/experiments/{experiment_id}/table2.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}},
            summary="Table 2's picture: CLIP score per variant and dataset with its spread")
def table2_png(experiment_id: ExperimentIdPath, session: SessionDep, settings: SettingsDep) -> Response:
    experiment, found = _tables(session, settings, experiment_id)
    return Response(tables.table2_png(found.rows, experiment.name), media_type="image/png")


@router.get("/experiments/{experiment_id}/runs.csv", response_class=Response,
            summary="One row per succeeded job and category: scores and seconds")
def runs_csv(experiment_id: ExperimentIdPath, session: SessionDep, settings: SettingsDep) -> Response:
    experiment, found = _tables(session, settings, experiment_id)
    return _csv(tables.runs_csv(found.records), f"experiment-{experiment.id}-runs.csv")
