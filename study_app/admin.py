"""The study room's JSON API, ``/studies...`` (and ``POST /experiments/{id}/study``): create,
open, pause, close and delete studies, their pairs, results (Table 1) and CSVs. Guarded by the
service's one dependency (``server.core.deps.require_access``: the API token or the web app's
session); included by the composition root."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, status
from fastapi.responses import JSONResponse, PlainTextResponse, Response

from server.core.deps import SessionDep, SettingsDep, require_access
from server.core.errors import Invalid
from server.core.text import ExperimentIdPath, StudyIdPath
from study_app.schemas import (ExperimentStudyCreate, ParticipantExclusion, StudyCreate,
                               StudyUpdate)
from study_app.services import experiment_study, pairs, results, studies

router = APIRouter(tags=["studies"], dependencies=[Depends(require_access)])


def bool_query(value: str | None, name: str) -> bool | None:
    if value is None:
        return None
    v = value.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise Invalid(f"{name} must be true or false, got {value!r}")


@router.post("/studies", status_code=status.HTTP_201_CREATED,
                   summary="Create an A/B study; its pairs are gathered from succeeded jobs")
def create_study(spec: StudyCreate, session: SessionDep, settings: SettingsDep,
                 dry_run: Annotated[str | None, Query(
                     description="true: answer the study and its design checks without "
                                 "creating it")] = None) -> dict:
    if bool_query(dry_run, "dry_run"):
        return JSONResponse(studies.dry_run_study(session, spec, settings.storage))
    study, added = studies.create_study(session, spec, settings.storage)
    detail = studies.study_detail(session, study)
    detail["pairs_added"] = added
    detail["design"] = pairs.design_report(session, study, settings.storage)
    return detail


@router.patch("/studies/{study_id}",
              summary="Open, pause or close a study; change its name and exclusion rule, and "
                      "its design settings until the first participant starts (409 after)")
def update_study(study_id: StudyIdPath, body: StudyUpdate, session: SessionDep) -> dict:
    study = studies.get_study(session, study_id)
    changes, anytime = body.design_changes(), body.anytime_changes()
    if not changes and not anytime and body.status is None:
        raise Invalid("nothing to change: send status or a setting to change")
    if changes or anytime:
        studies.update_design(session, study, changes, anytime)
    if body.status is not None:
        studies.set_status(session, study, body.status)
    return studies.study_summary(study)


@router.delete("/studies/{study_id}", status_code=status.HTTP_204_NO_CONTENT,
                     response_class=Response,
                     summary="Delete a study that has no choices yet (409 otherwise)")
def delete_study(study_id: StudyIdPath, session: SessionDep, settings: SettingsDep) -> Response:
    studies.delete_study(session, studies.get_study(session, study_id), settings.storage)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/studies/{study_id}/participants.csv", response_class=PlainTextResponse,
                  summary="Every participant: ids, start, finish, duration, answers, exclusion")
def get_participants_csv(study_id: StudyIdPath, session: SessionDep, exclude: str | None = None) -> Response:
    return _study_csv(session, study_id, exclude, "participants", results.participants_csv)


@router.put("/studies/{study_id}/participants/{code}/exclusion",
            summary="Exclude or include one participant (recorded, reversible; every table "
                    "and export follows)")
def set_exclusion(study_id: StudyIdPath, code: str, body: ParticipantExclusion,
                  session: SessionDep) -> dict:
    study = studies.get_study(session, study_id)
    participant = studies.set_exclusion(session, study, code, body.excluded)
    return {"participant": participant.code, "excluded_by_admin": participant.excluded_by_admin}


@router.get("/studies", summary="List studies")
def list_studies(session: SessionDep) -> list[dict]:
    return [studies.study_summary(s) for s in studies.all_studies(session)]


@router.get("/studies/{study_id}", summary="A study: pairs, participants, choices so far")
def get_study(study_id: StudyIdPath, session: SessionDep) -> dict:
    return studies.study_detail(session, studies.get_study(session, study_id))


@router.post("/studies/{study_id}/pairs/refresh",
                   summary="Add the pairs of jobs that succeeded since the study was created")
def refresh_pairs(study_id: StudyIdPath, session: SessionDep, settings: SettingsDep) -> dict:
    study = studies.get_study(session, study_id)
    added = pairs.add_pairs(session, study, settings.storage)
    session.commit()
    return {"pairs_added": added, **studies.study_detail(session, study),
            "design": pairs.design_report(session, study, settings.storage)}


@router.post("/experiments/{experiment_id}/study", tags=["experiments"],
                   summary="The experiment's study: its variants against its base, paired by run "
                           "and seed (created once; later calls add newly finished pairs)")
def study_from_experiment(experiment_id: ExperimentIdPath, session: SessionDep, settings: SettingsDep,
                          response: Response,
                          body: ExperimentStudyCreate | None = None) -> dict:
    study, added, created = experiment_study.study_from_experiment(
        session, settings.storage, experiment_id, body or ExperimentStudyCreate())
    response.status_code = status.HTTP_201_CREATED if created else status.HTTP_200_OK
    return {"created": created, "pairs_added": added, **studies.study_detail(session, study)}


@router.get("/studies/{study_id}/results",
                  summary="Preference table (Table 1): rate of A, n, Wilson 95% CI, binomial p")
def get_results(study_id: StudyIdPath, session: SessionDep,
                exclude: Annotated[str | None, Query(description="apply the exclusion rule "
                                                     "(default: the study's setting)")] = None) -> dict:
    return _study_results(session, study_id, exclude)[1]


@router.get("/studies/{study_id}/results.csv", response_class=PlainTextResponse,
                  summary="The preference table as CSV: one row per comparison")
def get_results_csv(study_id: StudyIdPath, session: SessionDep,
                    exclude: str | None = None) -> Response:
    study = studies.get_study(session, study_id)
    res = results.table1(session, study, bool_query(exclude, "exclude"))
    return _csv(results.results_csv(res), f"study-{study.id}-results.csv")


@router.get("/studies/{study_id}/results.png", response_class=Response,
                  responses={200: {"content": {"image/png": {}}}},
                  summary="Table 1's picture: preference rate of A per comparison and dataset, "
                          "95% interval, the 50% line")
def get_results_png(study_id: StudyIdPath, session: SessionDep, exclude: str | None = None) -> Response:
    study = studies.get_study(session, study_id)
    res = results.table1(session, study, bool_query(exclude, "exclude"))
    return Response(results.results_png(res), media_type="image/png")


@router.get("/studies/{study_id}/choices.csv", response_class=PlainTextResponse,
                  summary="Every choice, one row each")
def get_choices_csv(study_id: StudyIdPath, session: SessionDep, exclude: str | None = None) -> Response:
    return _study_csv(session, study_id, exclude, "choices", results.choices_csv)


def _study_results(session, study_id: str, exclude: str | None):
    """The study and its preference table, with ``?exclude=`` applied."""
    study = studies.get_study(session, study_id)
    return study, results.results(session, study, bool_query(exclude, "exclude"))


def _study_csv(session, study_id: str, exclude: str | None, name: str, table) -> Response:
    """``study-<id>-<name>.csv``: one row per participant or choice, ``?exclude=`` applied."""
    study = studies.get_study(session, study_id)
    return _csv(table(session, study, bool_query(exclude, "exclude")),
                f"study-{study.id}-{name}.csv")


def _csv(text: str, filename: str) -> Response:
    return Response(text, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})
