"""The web app's form for a study over methods: the methods with results on each scene, and
how many pairs the chosen methods give, before the study is created and opened. It calls
``study_app.services.method_study``, as ``POST /studies/methods`` does."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response
from pydantic import ValidationError

from server.core.deps import AccessDep, SessionDep
from server.core.errors import ServiceError
from server.core.http import validation_sentence
from server.webapp.pages import see_other
from study_app.method_design import design_summary
from study_app.method_schemas import MethodStudyCreate
from study_app.services import method_study
from study_app.web.pages import page

router = APIRouter()
PATH = "/method-studies/new"


def _scenes(session) -> list[dict[str, Any]]:
    """Per scene with results: its name and each method with its count of results."""
    from server.core.models import Scene
    from server.results.methods import scene_methods
    from sqlalchemy import select

    out = []
    for scene in session.scalars(select(Scene).order_by(Scene.name, Scene.id)):
        methods = [{"method": m.method, "kind": m.kind,
                    "results": sum(len(v) for v in m.by_context.values())}
                   for m in scene_methods(session, scene.id)]
        if methods:
            out.append({"id": scene.id, "name": scene.name, "methods": methods})
    return out


def _form_page(request: Request, access, session, form: dict[str, Any] | None = None,
               summary: dict | None = None, error: str | None = None,
               status_code: int = 200) -> Response:
    scenes = _scenes(session)
    methods = sorted({m["method"] for s in scenes for m in s["methods"]})
    return page(request, "method_study_new.html", access, status_code=status_code,
                title="New study over methods", scenes=scenes, methods=methods,
                form=form or {"name": "", "methods": [], "reference": "", "group_size": "30",
                              "catch_trials": "2"}, summary=summary, error=error)


@router.get(PATH, response_class=HTMLResponse)
def method_study_form(request: Request, access: AccessDep, session: SessionDep) -> Response:
    return _form_page(request, access, session)


@router.post(PATH)
async def method_study_post(request: Request, access: AccessDep, session: SessionDep) -> Response:
    """``action=count``: the form again with the pairs the methods give; ``action=create``:
    the study, then its page."""
    raw = await request.form()
    form = {"name": str(raw.get("name") or ""),
            "methods": [str(m) for m in raw.getlist("methods")],
            "reference": str(raw.get("reference") or ""),
            "group_size": str(raw.get("group_size") or "30"),
            "catch_trials": str(raw.get("catch_trials") or "0")}
    try:
        spec = MethodStudyCreate(name=form["name"] or "study over methods",
                                 methods=form["methods"], reference=form["reference"] or None,
                                 group_size=int(form["group_size"]),
                                 catch_trials=int(form["catch_trials"]))
    except (ValidationError, ValueError) as exc:
        sentence = (validation_sentence(exc.errors()) if isinstance(exc, ValidationError)
                    else "group size and catch trials are whole numbers")
        return _form_page(request, access, session, form, error=sentence, status_code=422)
    if raw.get("action") != "create":
        by_context, _, _ = method_study.available(session, None)
        try:
            summary = design_summary(by_context, spec.methods, spec.reference)
        except ValueError as exc:
            return _form_page(request, access, session, form, error=str(exc), status_code=422)
        return _form_page(request, access, session, form, summary=summary)
    try:
        study, _ = method_study.create_method_study(session, spec)
    except ServiceError as exc:
        return _form_page(request, access, session, form, error=exc.detail,
                          status_code=exc.status_code)
    return see_other(f"/app/studies/{study.id}")
