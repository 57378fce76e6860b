"""``/studies/methods`` and a study's ranking: studies over methods (the JSON API's part of
them; the participants' pages are every study's)."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, status
from fastapi.responses import PlainTextResponse, Response

from server.core.deps import SessionDep, require_access
from server.core.text import StudyIdPath
from study_app.method_schemas import MethodStudyCreate
from study_app.services import method_study, studies

router = APIRouter(tags=["studies"], dependencies=[Depends(require_access)])


@router.post("/studies/methods", status_code=status.HTTP_201_CREATED,
             summary="Create a study over methods: its pairs are results of the methods within "
                     "one scene and prompts")
def create_method_study(spec: MethodStudyCreate, session: SessionDep,
                        dry_run: Annotated[bool, Query(description=(
                            "true: answer the design (pairs per couple, contexts lacking a "
                            "method) without creating the study"))] = False) -> dict:
    study, summary = method_study.create_method_study(session, spec, dry_run=dry_run)
    if dry_run:
        session.rollback()
        return {"design": summary, "dry_run": True}
    detail = studies.study_detail(session, study)
    detail["methods"] = study.methods
    detail["design"] = summary
    return detail


@router.get("/studies/{study_id}/ranking", summary="The methods' matrix and Bradley-Terry ranking")
def ranking(study_id: StudyIdPath, session: SessionDep, exclusion: bool | None = None) -> dict:
    return method_study.ranking_of(session, studies.get_study(session, study_id),
                                   exclusion).to_dict()


@router.get("/studies/{study_id}/ranking.csv", response_class=PlainTextResponse)
def ranking_csv(study_id: StudyIdPath, session: SessionDep, exclusion: bool | None = None,
                table: Annotated[str, Query(pattern="^(matrix|scores)$")] = "matrix"
                ) -> PlainTextResponse:
    """`table=matrix`: every ordered pair overall, per scene and per prompt; `table=scores`:
    the Bradley-Terry ranking."""
    from study_app.ranking import matrix_csv, scores_csv

    r = method_study.ranking_of(session, studies.get_study(session, study_id), exclusion)
    return PlainTextResponse(matrix_csv(r) if table == "matrix" else scores_csv(r),
                             media_type="text/csv; charset=utf-8")


@router.get("/studies/{study_id}/ranking.png", response_class=Response)
def ranking_png(study_id: StudyIdPath, session: SessionDep, exclusion: bool | None = None) -> Response:
    from study_app.ranking import ranking_png as draw

    r = method_study.ranking_of(session, studies.get_study(session, study_id), exclusion)
    return Response(draw(r), media_type="image/png")
