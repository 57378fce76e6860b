"""The web app's study pages: the list and one study with its counts (and what was left out and
why), its participants (each can be excluded or included), pairs and Table 1, polled while
participants answer; its status (open, pause, close), a preview, and the form with every setting
``PATCH /studies/{id}`` changes (the design until the first participant starts); and the
experiment page's "Create the study" button. They call ``study_app.services``, as ``/studies``
does; the study's CSVs and picture are the JSON API's."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import ValidationError

from server.core.deps import AccessDep, SessionDep, SettingsDep
from server.core.errors import Invalid, ServiceError
from server.core.http import validation_sentence
from server.core.settings import get_settings
from server.webapp.pages import button, errors_as_page, field, fmt, see_other
from study_app.schemas import ExperimentStudyCreate, StudyUpdate
from study_app.services import pairs, results, studies
from study_app.services.experiment_study import study_from_experiment
from study_app.web.pages import page

router = APIRouter()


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
        "table1": table1, "counts": detail["counts"],
        "people": [{"code": p["participant"], "groups": p["groups"], "answered": p["answered"],
                    "median_s": fmt(p["median_response_ms"] / 1000, 1)
                    if p["median_response_ms"] is not None else "–",
                    "catch": f'{p["catch_failed"]} of {p["catch_trials"]}',
                    "left": _pct(p["left_choice_rate"]), "finished": p["finished"],
                    "practice": p["practice_done"], "no_webgl": p["no_webgl"],
                    "excluded": p["excluded"], "excluded_by": p["excluded_by"],
                    "decided": p["excluded_by_admin"]} for p in people],
        "exclusion_applied": res["exclusion"]["applied"],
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


#: The form's fields: every setting ``PATCH /studies/{id}`` takes but the status.
FORM_FIELDS = ("name", "title", "consent_text", "researcher_contact", "group_size",
               "groups_per_participant", "catch_trials", "lease_minutes", "platform",
               "completion_code", "completion_url", "return_url", "exclusion_enabled",
               "max_catch_failure_rate")
_NUMBERS = ("group_size", "groups_per_participant", "catch_trials", "lease_minutes")


def _current(study) -> dict[str, str]:
    values = {k: getattr(study, k) for k in FORM_FIELDS}
    values["exclusion_enabled"] = "on" if study.exclusion_enabled else ""
    return {k: "" if v is None else str(v) for k, v in values.items()}


def _study_page(request: Request, access, session, study, status_code: int = 200,
                design_error: str | None = None, form: dict[str, str] | None = None,
                saved: bool = False) -> Response:
    summary = study_summary(session, study)
    started = studies.participants_started(session, study)
    design = pairs.design_report(session, study, get_settings().storage)
    return page(request, "study.html", access, status_code=status_code, title=summary["name"],
                study=summary, design=form or _current(study), design_error=design_error,
                saved=saved, design_locked=started > 0 or study.status == "closed",
                closed=study.status == "closed", started_trials=started,
                participant_link=str(request.base_url).rstrip("/") + summary["participant_url"],
                preview_url=f"/study/{study.id}?preview=1", warnings=design["warnings"],
                repeats=design["repeats"],
                config={"status": f"/app/studies/{study.id}/status.json",
                        "picture": f"/studies/{study.id}/results.png"})


@router.get("/studies/{study_id}", response_class=HTMLResponse)
def study_page(study_id: str, request: Request, access: AccessDep, session: SessionDep,
               saved: str | None = None) -> Response:
    with errors_as_page(access):
        study = studies.get_study(session, study_id)
    return _study_page(request, access, session, study, saved=saved == "1")


def _typed(form, study) -> dict[str, str]:
    """The form's values; a field it does not send stays as it is (an unticked box is sent as
    absent, so the exclusion rule's box counts as sent with the rate)."""
    current = _current(study)
    out = {k: (field(form, k) or "").strip() if field(form, k) is not None else current[k]
           for k in FORM_FIELDS}
    if field(form, "max_catch_failure_rate") is not None:
        out["exclusion_enabled"] = "on" if field(form, "exclusion_enabled") else ""
    return out


def _design_body(typed: dict[str, str], study) -> StudyUpdate:
    """The form's fields as the API's ``PATCH`` body: what differs from the study (an empty
    optional field: none); the API refuses design changes once participants started."""
    current = _current(study)
    body: dict[str, Any] = {}
    for key in FORM_FIELDS:
        if typed[key] == current[key] or key in ("exclusion_enabled", "max_catch_failure_rate"):
            continue
        if key in _NUMBERS:
            if not typed[key].lstrip("-").isdigit():
                raise ValueError(f"{key.replace('_', ' ')} must be a whole number, got "
                                 f"{typed[key]!r}")
            body[key] = int(typed[key])
        else:
            body[key] = typed[key] or None
    rule = {"enabled": typed["exclusion_enabled"] == "on",
            "max_catch_failure_rate": typed["max_catch_failure_rate"]}
    if (rule["enabled"] != study.exclusion_enabled
            or typed["max_catch_failure_rate"] != current["max_catch_failure_rate"]):
        body["exclusion"] = rule
    return StudyUpdate(**body)


@router.post("/studies/{study_id}/design")
async def study_design(study_id: str, request: Request, access: AccessDep,
                       session: SessionDep) -> Response:
    """The study page's settings form: what ``PATCH /studies/{id}`` does; a refusal shows the
    page again with its sentence beside the form and the values as typed."""
    with errors_as_page(access):
        study = studies.get_study(session, study_id)
    typed = _typed(await request.form(), study)
    try:
        body = _design_body(typed, study)
        studies.update_design(session, study, body.design_changes(), body.anytime_changes())
    except ValidationError as exc:
        return _study_page(request, access, session, study, 422,
                           validation_sentence(exc.errors()), typed)
    except ValueError as exc:
        return _study_page(request, access, session, study, 422, str(exc), typed)
    except ServiceError as exc:
        session.rollback()
        return _study_page(request, access, session, study, exc.status_code, exc.detail, typed)
    return see_other(f"/app/studies/{study.id}?saved=1")


@router.post("/studies/{study_id}/status")
async def study_status_form(study_id: str, request: Request, access: AccessDep,
                            session: SessionDep) -> Response:
    """Open, pause or close the study (a closed one stays closed)."""
    with errors_as_page(access):
        study = studies.get_study(session, study_id)
        studies.set_status(session, study, field(await request.form(), "status") or "")
    return see_other(f"/app/studies/{study.id}")


_DECISIONS = {"exclude": True, "include": False, "rule": None}


@router.post("/studies/{study_id}/participants/{code}/exclusion")
async def participant_exclusion(study_id: str, code: str, request: Request, access: AccessDep,
                                session: SessionDep) -> Response:
    """Exclude or include one participant, or leave them to the catch-trial rule again."""
    with errors_as_page(access):
        study = studies.get_study(session, study_id)
        decision = field(await request.form(), "decision") or ""
        if decision not in _DECISIONS:
            raise Invalid(f"decision must be exclude, include or rule, got {decision!r}")
        studies.set_exclusion(session, study, code, _DECISIONS[decision])
    return see_other(f"/app/studies/{study.id}#participants")


@router.get("/studies/{study_id}/status.json")
def study_status(study_id: str, access: AccessDep, session: SessionDep) -> JSONResponse:
    """Participants, choices per pair and Table 1, polled by the study page."""
    study = studies.get_study(session, study_id)
    return JSONResponse(study_summary(session, study), headers={"Cache-Control": "no-store"})


@router.post("/experiments/{experiment_id}/study")
async def experiment_study(experiment_id: str, access: AccessDep, settings: SettingsDep,
                           session: SessionDep) -> Response:
    """The experiment page's "Create the study" button: ``POST /experiments/{id}/study`` with its
    defaults, then the study's page."""
    return await button(access, lambda made: f"/app/studies/{made[0].id}", study_from_experiment,
                        session, settings.storage, experiment_id, ExperimentStudyCreate())
