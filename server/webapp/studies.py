"""The web app's study pages: the list and one study with its participants, pairs and Table 1,
polled while participants answer. They call ``study_app.services``, as ``/studies`` does; the
study's CSVs and picture are the JSON API's."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response

from server.core.deps import AccessDep, SessionDep
from server.webapp.pages import download_redirect, errors_as_page, fmt, page
from study_app.services import results, studies

router = APIRouter()

#: The study's files, served by ``/studies/{id}/<name>``.
STUDY_FILES = ("results.png", "results.csv", "choices.csv", "participants.csv")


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


@router.get("/studies/{study_id}", response_class=HTMLResponse)
def study_page(study_id: str, request: Request, access: AccessDep,
               session: SessionDep) -> Response:
    with errors_as_page(access):
        study = studies.get_study(session, study_id)
    summary = study_summary(session, study)
    return page(request, "study.html", access, title=summary["name"], study=summary,
                participant_link=str(request.base_url).rstrip("/") + summary["participant_url"],
                config={"status": f"/app/studies/{study.id}/status.json",
                        "picture": f"/studies/{study.id}/results.png"})


@router.get("/studies/{study_id}/status.json")
def study_status(study_id: str, access: AccessDep, session: SessionDep) -> JSONResponse:
    """Participants, choices per pair and Table 1, polled by the study page."""
    study = studies.get_study(session, study_id)
    return JSONResponse(study_summary(session, study), headers={"Cache-Control": "no-store"})


@router.get("/studies/{study_id}/{name}")
def study_file(study_id: str, name: str, access: AccessDep) -> Response:
    """The study's CSVs and picture at the web app's old addresses: the JSON API's routes."""
    if name not in STUDY_FILES:
        return JSONResponse({"detail": f"no study file called {name!r}"}, status_code=404)
    return download_redirect(f"/studies/{study_id}/{name}")
