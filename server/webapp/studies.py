"""The web app's study pages: the list and one study with its participants, pairs and Table 1,
polled while participants answer, and the form that changes its group size, catch trials and
completion link until the first participant starts. They call ``study_app.services``, as
``/studies`` does; the study's CSVs and picture are the JSON API's."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import ValidationError

from server.core.deps import AccessDep, SessionDep
from server.core.errors import ServiceError
from server.core.http import validation_sentence
from server.webapp.pages import errors_as_page, field, fmt, page, see_other
from study_app.schemas import StudyUpdate
from study_app.services import results, studies

router = APIRouter()

#: The study's files, served by ``/studies/{id}/<name>``.


def _pct(x: Any) -> str:
    return "–" if x is None else f"{100 * x:.0f}%"


def study_summary(session, study) -> dict[str, Any]:
    """Participants, choices per pair and Table 1 of a study, as its page and script show them."""
    detail = studies.study_detail(session, study)
    res = results.table1(session, study)
    people = detail["participants"]
    table1 = []
    for row in res["table"]:
        for col in res["columns"]:
            c = row["cells"][col]
            table1.append({"comparison": row["comparison"], "dataset": col, "n": c["n"],
                           "k": c["k"], "rate": _pct(c["rate_a"]),
                           "ci": (f'{_pct(c["ci_low"])} – {_pct(c["ci_high"])}'
                                  if c["ci_low"] is not None else "–"),
                           "p": fmt(c["p_value"], 3)})
    return {
        "id": study.id, "name": detail["name"], "title": detail["title"],
        "status": detail["status"], "participant_url": detail["participant_url"],
        "started": len(people), "finished": sum(1 for p in people if p["finished"]),
        "choices": detail["choices"],
        "comparisons": [{"name": c["name"], "pairs": c["pairs"],
                         "choices": detail["choices_by_comparison"].get(c["name"], 0)}
                        for c in detail["comparisons"]],
        "pairs": [{"id": p["id"], "comparison": p["comparison"], "dataset": p["dataset"],
                   "prompt": p["prompt"], "assigned": p["assigned"], "judged": p["judged"]}
                  for p in detail["pairs"]],
        "table1": table1,
    }


@router.get("/studies", response_class=HTMLResponse)
def studies_page(request: Request, access: AccessDep, session: SessionDep) -> Response:
    rows = []
    for study in studies.all_studies(session):
        d = studies.study_detail(session, study)
        people = d["participants"]
        rows.append({"id": d["id"], "name": d["name"], "status": d["status"],
                     "pairs": len(d["pairs"]), "started": len(people),
                     "finished": sum(1 for p in people if p["finished"]), "choices": d["choices"]})
    return page(request, "studies.html", access, title="Studies", studies=rows)


def _study_page(request: Request, access, session, study, status_code: int = 200,
                design_error: str | None = None, form: dict[str, str] | None = None,
                saved: bool = False) -> Response:
    summary = study_summary(session, study)
    started = studies.participants_started(session, study)
    design = form or {"group_size": str(study.group_size),
                      "catch_trials": str(study.catch_trials),
                      "completion_url": study.completion_url or ""}
    return page(request, "study.html", access, status_code=status_code, title=summary["name"],
                study=summary, design=design, design_error=design_error, saved=saved,
                design_locked=started > 0 or study.status == "closed", started_trials=started,
                participant_link=str(request.base_url).rstrip("/") + summary["participant_url"],
                config={"status": f"/app/studies/{study.id}/status.json",
                        "picture": f"/studies/{study.id}/results.png"})


@router.get("/studies/{study_id}", response_class=HTMLResponse)
def study_page(study_id: str, request: Request, access: AccessDep, session: SessionDep,
               saved: str | None = None) -> Response:
    with errors_as_page(access):
        study = studies.get_study(session, study_id)
    return _study_page(request, access, session, study, saved=saved == "1")


def _typed(form) -> dict[str, str]:
    return {k: (field(form, k) or "").strip()
            for k in ("group_size", "catch_trials", "completion_url")}


def _design_body(typed: dict[str, str]) -> StudyUpdate:
    """The form's fields as the API's ``PATCH`` body (an empty link: none)."""
    body: dict[str, Any] = {"completion_url": typed["completion_url"] or None}
    for key in ("group_size", "catch_trials"):
        if not typed[key].lstrip("-").isdigit():
            raise ValueError(f"{key.replace('_', ' ')} must be a whole number, got "
                             f"{typed[key]!r}")
        body[key] = int(typed[key])
    return StudyUpdate(**body)


@router.post("/studies/{study_id}/design")
async def study_design(study_id: str, request: Request, access: AccessDep,
                       session: SessionDep) -> Response:
    """The study page's settings form: what ``PATCH /studies/{id}`` does; a refusal shows the
    page again with its sentence beside the form and the values as typed."""
    with errors_as_page(access):
        study = studies.get_study(session, study_id)
    typed = _typed(await request.form())
    try:
        body = _design_body(typed)
        studies.update_design(session, study, body.design_changes())
    except ValidationError as exc:
        return _study_page(request, access, session, study, 422,
                           validation_sentence(exc.errors()), typed)
    except ValueError as exc:
        return _study_page(request, access, session, study, 422, str(exc), typed)
    except ServiceError as exc:
        session.rollback()
        return _study_page(request, access, session, study, exc.status_code, exc.detail, typed)
    return see_other(f"/app/studies/{study.id}?saved=1")


@router.get("/studies/{study_id}/status.json")
def study_status(study_id: str, access: AccessDep, session: SessionDep) -> JSONResponse:
    """Participants, choices per pair and Table 1, polled by the study page."""
    study = studies.get_study(session, study_id)
    return JSONResponse(study_summary(session, study), headers={"Cache-Control": "no-store"})
