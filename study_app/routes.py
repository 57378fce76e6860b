"""HTTP routes of the study toolbox, mounted into the service's app (``server.app``) by
``include_study``.

* ``admin_router``: ``/studies...`` JSON and CSV, guarded by the service's API token.
* ``participant_router``: ``/study/{study_id}...`` HTML pages, the choice endpoint and the
  meshes. A participant is identified by a cookie holding their participant code (scoped to the
  study's path); they can also type the code, or arrive with ``?pid=<external id>``.
* Static files: ``/study/static`` (viewer script and styles from ``static/``) and three.js from
  ``node_modules/three`` (``npm ci``) under ``/study/vendor/three/build`` and
  ``/study/vendor/three/jsm`` (the ``examples/jsm`` add-ons).

Nothing a participant receives names a setting: pages carry the prompt and opaque hex tokens,
meshes are fetched as ``/study/{id}/asset/<token>.glb``.
"""
from __future__ import annotations

import gzip
import logging
import os
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, Form, Query, Request, status
from fastapi.responses import (HTMLResponse, JSONResponse, PlainTextResponse,
                               RedirectResponse, Response, StreamingResponse)
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from sqlalchemy import select

from server.core.deps import SessionDep, SettingsDep, require_token
from server.core.errors import Invalid, NotFound, ServiceError
from study_app.models import Participant, Study
from study_app.schemas import ChoiceIn, StudyCreate
from study_app.services import assets, pairs, participation, results, studies

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parent.parent
STATIC_DIR = REPO_ROOT / "static"
TEMPLATES = Jinja2Templates(directory=str(Path(__file__).resolve().parent / "templates"))
COOKIE = "participant"
COOKIE_MAX_AGE = 180 * 24 * 3600


def node_modules_dir() -> Path:
    return Path(os.environ.get("LASST_NODE_MODULES", REPO_ROOT / "node_modules"))


# --- admin ----------------------------------------------------------------------------------------
admin_router = APIRouter(tags=["studies"], dependencies=[Depends(require_token)])


def _bool_query(value: str | None, name: str) -> bool | None:
    if value is None:
        return None
    v = value.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise Invalid(f"{name} must be true or false, got {value!r}")


@admin_router.post("/studies", status_code=status.HTTP_201_CREATED,
                   summary="Create an A/B study; its pairs are gathered from succeeded jobs")
def create_study(spec: StudyCreate, session: SessionDep, settings: SettingsDep) -> dict:
    study, added = studies.create_study(session, spec, settings.storage)
    detail = studies.study_detail(session, study)
    detail["pairs_added"] = added
    return detail


@admin_router.get("/studies", summary="List studies")
def list_studies(session: SessionDep) -> list[dict]:
    return [studies.study_summary(s)
            for s in session.scalars(select(Study).order_by(Study.created_at)).all()]


@admin_router.get("/studies/{study_id}", summary="A study: pairs, participants, choices so far")
def get_study(study_id: str, session: SessionDep) -> dict:
    return studies.study_detail(session, studies.get_study(session, study_id))


@admin_router.post("/studies/{study_id}/pairs/refresh",
                   summary="Add the pairs of jobs that succeeded since the study was created")
def refresh_pairs(study_id: str, session: SessionDep, settings: SettingsDep) -> dict:
    study = studies.get_study(session, study_id)
    added = pairs.add_pairs(session, study, settings.storage)
    session.commit()
    return {"pairs_added": added, **studies.study_detail(session, study)}


@admin_router.get("/studies/{study_id}/results",
                  summary="Preference table (Table 1): rate of A, n, Wilson 95% CI, binomial p")
def get_results(study_id: str, session: SessionDep,
                exclude: Annotated[str | None, Query(description="apply the exclusion rule "
                                                     "(default: the study's setting)")] = None) -> dict:
    study = studies.get_study(session, study_id)
    return results.results(session, study, _bool_query(exclude, "exclude"))


@admin_router.get("/studies/{study_id}/results.csv", response_class=PlainTextResponse,
                  summary="The preference table as CSV: one row per comparison")
def get_results_csv(study_id: str, session: SessionDep,
                    exclude: str | None = None) -> Response:
    study = studies.get_study(session, study_id)
    res = results.results(session, study, _bool_query(exclude, "exclude"))
    return _csv(results.results_csv(res), f"study-{study.id}-results.csv")


@admin_router.get("/studies/{study_id}/choices.csv", response_class=PlainTextResponse,
                  summary="Every choice, one row each")
def get_choices_csv(study_id: str, session: SessionDep, exclude: str | None = None) -> Response:
    study = studies.get_study(session, study_id)
    return _csv(results.choices_csv(session, study, _bool_query(exclude, "exclude")),
                f"study-{study.id}-choices.csv")


def _csv(text: str, filename: str) -> Response:
    return Response(text, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"'})


# --- participants ---------------------------------------------------------------------------------
participant_router = APIRouter(prefix="/study", tags=["study participants"])


def _page(request: Request, name: str, study: Study, status_code: int = 200, **ctx) -> HTMLResponse:
    resp = TEMPLATES.TemplateResponse(request, name, {"study": study, "title": study.title, **ctx},
                                      status_code=status_code)
    resp.headers["Cache-Control"] = "no-store"
    resp.headers["Referrer-Policy"] = "no-referrer"
    return resp


def _set_cookie(resp: Response, request: Request, study: Study, participant: Participant) -> None:
    resp.set_cookie(COOKIE, participant.code, max_age=COOKIE_MAX_AGE, path=f"/study/{study.id}",
                    httponly=True, samesite="lax", secure=request.url.scheme == "https")


def _participant(request: Request, session, study: Study) -> Participant | None:
    return participation.find_participant(session, study, request.cookies.get(COOKIE))


def _study_and_participant(request: Request, session, study_id: str
                           ) -> tuple[Study, Participant | None]:
    study = studies.get_study(session, study_id)
    return study, _participant(request, session, study)


def _to_trial(study: Study) -> RedirectResponse:
    return RedirectResponse(f"/study/{study.id}/trial", status_code=status.HTTP_303_SEE_OTHER)


def _to_consent(study: Study) -> RedirectResponse:
    return RedirectResponse(f"/study/{study.id}", status_code=status.HTTP_303_SEE_OTHER)


def _enter(request: Request, study: Study, participant: Participant) -> RedirectResponse:
    """On to the participant's trial, remembering them in the study's cookie."""
    resp = _to_trial(study)
    _set_cookie(resp, request, study, participant)
    return resp


@participant_router.get("/{study_id}", response_class=HTMLResponse, summary="Consent page")
def consent_page(study_id: str, request: Request, session: SessionDep,
                 pid: Annotated[str | None, Query(max_length=255)] = None) -> Response:
    study = studies.get_study(session, study_id)
    known = participation.find_external(session, study, pid) if pid else None
    if known is not None:  # a crowdsourcing site sends the same id again: resume
        return _enter(request, study, known)
    current = _participant(request, session, study)
    return _page(request, "consent.html", study, pid=pid or "", current=current, error=None)


@participant_router.post("/{study_id}/consent", summary="I agree: enrol and start")
def consent(study_id: str, request: Request, session: SessionDep,
            pid: Annotated[str, Form(max_length=255)] = "") -> Response:
    study = studies.get_study(session, study_id)
    participant = participation.enrol(session, study, external_id=pid or None,
                                      user_agent=request.headers.get("user-agent"))
    return _enter(request, study, participant)


@participant_router.post("/{study_id}/resume", summary="Continue with a participant code")
def resume(study_id: str, request: Request, session: SessionDep,
           code: Annotated[str, Form(max_length=64)] = "") -> Response:
    study = studies.get_study(session, study_id)
    participant = participation.find_participant(session, study, code)
    if participant is None:
        return _page(request, "consent.html", study, status_code=404, pid="", current=None,
                     error="We do not know this participant code. Please check it and try again.")
    return _enter(request, study, participant)


@participant_router.get("/{study_id}/trial", response_class=HTMLResponse,
                        summary="The participant's current trial (or a break, or the end)")
def trial_page(study_id: str, request: Request, session: SessionDep) -> Response:
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return _to_consent(study)
    st = participation.state(session, study, participant)
    groups_total = study.groups_per_participant
    if st.kind == "empty":
        return _page(request, "error.html", study, status_code=503,
                     message="There are no rooms to compare yet. Please come back later.")
    if st.kind == "done":
        return _page(request, "end.html", study, participant=participant)
    if st.kind == "break":
        return _page(request, "break.html", study, participant=participant, group=st.group,
                     groups_total=groups_total)
    participation.mark_shown(session, st.trial)
    view = participation.trial_view(session, study, st.trial)
    base = f"/study/{study.id}"
    config = {
        "trial": st.trial.token,
        "position": st.position,
        "count": st.group_trials,
        "meshes": {k: f"{base}/asset/{view[k]}.glb" for k in ("original", "left", "right")},
        "choiceUrl": f"{base}/choice",
        "nextUrl": f"{base}/trial",
    }
    return _page(request, "trial.html", study, participant=participant, group=st.group,
                 groups_total=groups_total, position=st.position, count=st.group_trials,
                 prompt=view["prompt"], config=config)


@participant_router.post("/{study_id}/next", summary="Start the next group after a break")
def next_group(study_id: str, request: Request, session: SessionDep) -> Response:
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return _to_consent(study)
    st = participation.state(session, study, participant)
    if st.kind == "break":
        participation.draw_next_group(session, study, participant)
    return _to_trial(study)


@participant_router.post("/{study_id}/choice", summary="Record the choice of one trial (idempotent)")
def post_choice(study_id: str, body: ChoiceIn, request: Request, session: SessionDep) -> JSONResponse:
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return JSONResponse({"detail": "no participant: open the study link first"},
                            status_code=status.HTTP_403_FORBIDDEN)
    choice, created = participation.record_choice(session, participant, body.trial, body.side,
                                                  body.response_ms)
    return JSONResponse({"recorded": True, "duplicate": not created, "side": choice.side,
                         "next": f"/study/{study.id}/trial"},
                        status_code=status.HTTP_201_CREATED if created else status.HTTP_200_OK)


@participant_router.get("/{study_id}/asset/{token}.glb", summary="A mesh for the viewer (GLB)",
                        response_class=Response)
def asset(study_id: str, token: str, request: Request, session: SessionDep,
          settings: SettingsDep) -> Response:
    study = studies.get_study(session, study_id)
    if _participant(request, session, study) is None:
        raise NotFound("no such asset")
    storage = settings.storage
    key = assets.asset_file(session, study, token, storage)
    headers = {"Cache-Control": "private, max-age=86400", "Vary": "Accept-Encoding"}
    if "gzip" in request.headers.get("accept-encoding", "").lower():
        return storage.response(key, "model/gltf-binary",
                                headers={**headers, "Content-Encoding": "gzip"})

    def inflated():
        with storage.open(key) as raw, gzip.GzipFile(fileobj=raw, mode="rb") as gz:
            while chunk := gz.read(1024 * 1024):
                yield chunk

    return StreamingResponse(inflated(), media_type="model/gltf-binary", headers=headers)


# --- wiring ---------------------------------------------------------------------------------------
def _wants_html(request: Request) -> bool:
    path = request.url.path
    return (path.startswith("/study/") and not path.endswith("/choice")
            and "/asset/" not in path and "text/html" in request.headers.get("accept", ""))


def error_page(request: Request, exc: ServiceError) -> Response | None:
    """A participant's page answers an error as an HTML page; anything else is left to JSON."""
    if not _wants_html(request):
        return None
    return HTMLResponse(TEMPLATES.get_template("error.html").render(
        title="Room style study", message=exc.detail), status_code=exc.status_code)


async def _vendor_missing(request: Request) -> Response:
    return JSONResponse({"detail": "three.js is not installed on the server: run `npm ci` in "
                                   "the repository root"}, status_code=503)


def include_study(app: FastAPI) -> None:
    """Mount the study toolbox into the service's app (static files first, then the routers)."""
    app.mount("/study/static", StaticFiles(directory=str(STATIC_DIR)), name="study-static")
    three = node_modules_dir() / "three"
    if (three / "build" / "three.module.js").is_file():
        app.mount("/study/vendor/three/build", StaticFiles(directory=str(three / "build")),
                  name="three-build")
        app.mount("/study/vendor/three/jsm", StaticFiles(directory=str(three / "examples" / "jsm")),
                  name="three-jsm")
    else:
        log.warning("three.js not found under %s: the study viewer needs `npm ci`", three)
        app.add_api_route("/study/vendor/three/{path:path}", _vendor_missing,
                          include_in_schema=False)
    app.include_router(admin_router)
    app.include_router(participant_router)

