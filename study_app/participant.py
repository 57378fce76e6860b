"""The study's participant pages, ``/study/{study_id}...``: consent, the instructions with one
practice trial, trials, breaks, the end,
the choice endpoint and the meshes (``study_app.app`` mounts them as the ``/study``
sub-application).

A participant is identified by a cookie holding their participant code (scoped to the study's
path); they can also type the code, or arrive with ``?pid=<external id>``. Nothing a participant
receives names a setting: pages carry the prompt and opaque hex tokens; a trial fetches the
room's geometry once per scene (``/study/{id}/room/<name>.glb``) and per trial two colour
payloads (``/study/{id}/colors/<name>.bin``) under names fresh for every trial.
"""
from __future__ import annotations

import gzip
import logging
import re
import shutil
import tempfile
from pathlib import Path
from typing import Annotated
from urllib.parse import quote

from fastapi import APIRouter, Form, Query, Request, status
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from fastapi.routing import APIRoute
from starlette.background import BackgroundTask

from server.core import auth, throttle
from server.core.deps import SessionDep, SettingsDep, live_session
from server.core.errors import Conflict, Gone, NotFound
from server.core.pages import page_templates
from server.core.request_guards import cap_router_bodies
from server.core.threejs import import_map
from server.core.viewer_mesh import open_gz
from server.core.text import StudyIdPath
from study_app.admin import bool_query
from study_app.models import Participant, Study
from study_app.schemas import ChoiceIn, PracticeChoiceIn
from study_app.services import assets, participation, studies, trial_assets
from study_app.trial_config import trial_config

log = logging.getLogger(__name__)

PREFIX = "/study"
TEMPLATES = page_templates(Path(__file__).resolve().parent / "templates")
IMPORT_MAP = import_map(PREFIX + "/vendor/three")
COOKIE = "participant"
COOKIE_MAX_AGE = 180 * 24 * 3600


def unique_id(route: APIRoute) -> str:
    """A route's OpenAPI operation id, named by its full path under ``/study`` (as when these
    routes were part of the service's app)."""
    return re.sub(r"\W", "_", f"{route.name}{PREFIX}{route.path_format}") + \
        f"_{sorted(route.methods)[0].lower()}"


#: The body cap of every participant endpoint (a choice or a consent form is a few hundred
#: bytes), applied by the one request guard (``server.core.request_guards``) before a byte is
#: read, as every other body's.
PARTICIPANT_BODY_LIMIT = 64 * 1024


router = APIRouter(tags=["study participants"], generate_unique_id_function=unique_id)

# URL parameters of each crowd platform: (participant id, platform's study id, session id).
PLATFORM_PARAMS = {
    "none": ("pid", None, None),
    "prolific": ("PROLIFIC_PID", "STUDY_ID", "SESSION_ID"),
    "mturk": ("workerId", "hitId", "assignmentId"),
}


def platform_ids(study: Study, query) -> tuple[str | None, str | None, str | None]:
    """(pid, platform study id, session id) from a link's query, by the study's platform."""
    pid_key, study_key, session_key = PLATFORM_PARAMS[study.platform]
    pid = query.get(pid_key) or query.get("pid")
    get = lambda k: query.get(k) if k else None  # noqa: E731
    return pid, get(study_key), get(session_key)


def _page(request: Request, name: str, study: Study, status_code: int = 200, **ctx) -> HTMLResponse:
    resp = TEMPLATES.TemplateResponse(
        request, name, {"study": study, "title": study.title, "import_map": IMPORT_MAP, **ctx},
        status_code=status_code)
    resp.headers["Cache-Control"] = "no-store"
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


def _to_start(study: Study, participant: Participant) -> RedirectResponse:
    """Where a participant goes on: the instructions and practice trial first, once."""
    if participant.practice_done_at is None:
        return RedirectResponse(f"/study/{study.id}/instructions",
                                status_code=status.HTTP_303_SEE_OTHER)
    return _to_trial(study)


def _enter(request: Request, study: Study, participant: Participant) -> RedirectResponse:
    """On to the participant's instructions or trial, remembering them in the study's cookie."""
    resp = _to_start(study, participant)
    _set_cookie(resp, request, study, participant)
    return resp


def _is_admin(request: Request, settings, token: str | None) -> bool:
    """The researcher: the API token (``Authorization: Bearer`` or ``&token=``) or the web app's
    session cookie."""
    expected = settings.resolve_api_token(create=True)
    header = request.headers.get("authorization", "")
    given = header[7:] if header.lower().startswith("bearer ") else token
    if auth.token_matches(given, expected):
        return True
    return live_session(request, expected) is not None


def _ask_code(request: Request, study: Study, pid: str, status_code: int = 200,
              error: str | None = None) -> HTMLResponse:
    return _page(request, "code.html", study, status_code=status_code, pid=pid, error=error)


@router.get("/{study_id}", response_class=HTMLResponse, summary="Consent page")
def consent_page(study_id: StudyIdPath, request: Request, session: SessionDep, settings: SettingsDep,
                 pid: Annotated[str | None, Query(max_length=255)] = None) -> Response:
    """Also ``?preview=1`` with the admin token (``Authorization: Bearer`` or ``&token=``): a
    preview run of the real pages that records nothing into the results; and the crowd
    platform's own parameters (``PROLIFIC_PID``..., ``workerId``...), read from the query."""
    study = studies.get_study(session, study_id)
    if bool_query(request.query_params.get("preview"), "preview"):
        if not _is_admin(request, settings, request.query_params.get("token")):
            raise NotFound("no such study")
        current = _participant(request, session, study)
        if current is None or not current.is_preview:
            current = participation.enrol(session, study, preview=True,
                                          user_agent=request.headers.get("user-agent"))
        return _enter(request, study, current)
    pid, study_ref, session_ref = platform_ids(study, request.query_params)
    current = _participant(request, session, study)
    known = participation.find_external(session, study, pid) if pid else None
    if known is not None:
        if current is not None and current.id == known.id:
            return _to_start(study, current)
        # A known participant id alone proves nothing: the code (or the cookie) resumes.
        return _ask_code(request, study, pid)
    if current is None:
        participation.check_open(study)
    # MTurk shows the page before the worker accepts the HIT: nothing may start then.
    hit_preview = study.platform == "mturk" and session_ref == "ASSIGNMENT_ID_NOT_AVAILABLE"
    return _page(request, "consent.html", study, pid=pid or "", study_ref=study_ref or "",
                 session_ref=session_ref or "", current=current, error=None,
                 hit_preview=hit_preview, minutes=studies.expected_minutes(session, study))


@router.post("/{study_id}/consent", summary="I agree: enrol and start")
def consent(study_id: StudyIdPath, request: Request, session: SessionDep, settings: SettingsDep,
            pid: Annotated[str, Form(max_length=255)] = "",
            study_ref: Annotated[str, Form(max_length=255)] = "",
            session_ref: Annotated[str, Form(max_length=255)] = "") -> Response:
    study = studies.get_study(session, study_id)
    if pid and participation.find_external(session, study, pid) is not None:
        current = _participant(request, session, study)
        if current is None or current.external_id != pid.strip():
            return _ask_code(request, study, pid)
        return _enter(request, study, current)
    try:
        participant = participation.enrol(
            session, study, external_id=pid or None, user_agent=request.headers.get("user-agent"),
            platform_study_id=study_ref or None, platform_session_id=session_ref or None,
            address=request.client.host if request.client else None,
            limits=participation.EnrolLimits.from_settings(settings), new_only=True)
    except participation.ExternalIdTaken:  # a concurrent enrolment with the same pid won
        return _ask_code(request, study, pid)
    return _enter(request, study, participant)


@router.post("/{study_id}/decline", summary="I do not agree: leave the study")
def decline(study_id: StudyIdPath, request: Request, session: SessionDep) -> Response:
    study = studies.get_study(session, study_id)
    if study.return_url:
        return RedirectResponse(study.return_url, status_code=status.HTTP_303_SEE_OTHER)
    return _page(request, "declined.html", study)


@router.post("/{study_id}/resume", summary="Continue with a participant code")
def resume(study_id: StudyIdPath, request: Request, session: SessionDep, settings: SettingsDep,
           code: Annotated[str, Form(max_length=64)] = "",
           pid: Annotated[str, Form(max_length=255)] = "") -> Response:
    study = studies.get_study(session, study_id)
    rule = throttle.Limit(throttle.PARTICIPANT_CODE, settings.code_failures,
                          settings.throttle_window_s)
    client = request.client.host if request.client else None
    wait = throttle.retry_after(session, rule, client)  # before the code: a right one waits too
    if wait is not None:
        message = f"Too many unknown participant codes from here; please try again in {wait} seconds."
        resp = (_ask_code(request, study, pid, status_code=429, error=message) if pid else
                _page(request, "consent.html", study, status_code=429, pid="", study_ref="",
                      session_ref="", current=None, error=message, hit_preview=False,
                      minutes=studies.expected_minutes(session, study)))
        resp.headers["Retry-After"] = str(wait)
        return resp
    participant = participation.find_participant(session, study, code)
    if participant is None or (pid and participant.external_id != pid.strip()):
        throttle.record_failure(session, rule, client)
        message = "We do not know this participant code. Please check it and try again."
        if pid:
            return _ask_code(request, study, pid, status_code=404, error=message)
        return _page(request, "consent.html", study, status_code=404, pid="", study_ref="",
                     session_ref="", current=None, error=message, hit_preview=False,
                     minutes=studies.expected_minutes(session, study))
    throttle.record_success(session, rule, client)
    return _enter(request, study, participant)


def _completion_url(study: Study, participant: Participant) -> str:
    return study.completion_url.replace("{code}", quote(participant.completion_code, safe=""))


def _participant_state(request: Request, session, study_id: str):
    """The study, its participant (None: not begun, send them to consent) and where they stand;
    a closed study turns participants away, previews go on."""
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return study, None, None
    if not participant.is_preview:
        participation.check_open(study)
    return study, participant, participation.state(session, study, participant)


@router.get("/{study_id}/trial", response_class=HTMLResponse,
                        summary="The participant's current trial (or a break, or the end)")
def trial_page(study_id: StudyIdPath, request: Request, session: SessionDep) -> Response:
    study, participant, st = _participant_state(request, session, study_id)
    if participant is None:
        return _to_consent(study)
    # "group 1 of 10" only when there are pairs for 10 groups.
    groups_total = participation.groups_for(session, study)
    if st.kind == "empty":
        return _page(request, "error.html", study, status_code=503,
                     message="There are no rooms to compare yet. Please come back later.")
    if st.kind == "done":
        if study.completion_url and not participant.is_preview:
            return RedirectResponse(_completion_url(study, participant),
                                    status_code=status.HTTP_303_SEE_OTHER)
        return _page(request, "end.html", study, participant=participant)
    if st.kind == "break":
        return _page(request, "break.html", study, participant=participant, group=st.group,
                     groups_total=groups_total)
    participation.mark_shown(session, st.trial)
    view = participation.trial_view(session, study, st.trial)
    pair = participation.trial_pair(session, st.trial)
    base = f"/study/{study.id}"
    if study.methods:   # results made elsewhere: whole meshes, every one in one structure
        rooms = {"meshes": {k: f"{base}/asset/{view[k]}.glb" for k in ("original", "left",
                                                                      "right")}}
    else:
        rooms = {"room": f"{base}/room/{trial_assets.room_name(participant, pair.asset_original)}"
                         ".glb",
                 "colors": {k: f"{base}/colors/{view[k]}.bin" for k in ("left", "right")}}
    config = trial_config(
        **rooms, trial=st.trial.token, position=st.position, count=st.group_trials,
        shownMs=participation.shown_ms(st.trial), choiceUrl=f"{base}/choice",
        nextUrl=f"{base}/trial", noWebglUrl=f"{base}/no-webgl")
    return _page(request, "trial.html", study, participant=participant, group=st.group,
                 groups_total=groups_total, position=st.position, count=st.group_trials,
                 prompt=view["prompt"], config=config)


@router.get("/{study_id}/instructions", response_class=HTMLResponse,
            summary="What to judge, and one practice trial (shown once, before the first group)")
def instructions_page(study_id: StudyIdPath, request: Request, session: SessionDep,
                      settings: SettingsDep) -> Response:
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return _to_consent(study)
    if not participant.is_preview:
        participation.check_open(study)
    practice = trial_assets.practice_for(session, study, participant, settings.storage)
    if participant.practice_done_at is not None or practice is None:
        return _to_trial(study)
    base = f"/study/{study.id}"
    config = trial_config(
        room=f"{base}/room/{trial_assets.room_name(participant, practice.pair.asset_original)}.glb",
        colors={k: f"{base}/colors/{practice.names[k]}.bin" for k in ("left", "right")},
        practice=True, trial="practice", shownMs=0, choiceUrl=f"{base}/practice/choice",
        nextUrl=f"{base}/trial", noWebglUrl=f"{base}/no-webgl")
    return _page(request, "instructions.html", study, participant=participant, practice=True,
                 prompt=participation.describe_pair(session, practice.pair), config=config)


@router.post("/{study_id}/practice/choice",
             summary="Answer the practice trial (not recorded as a choice; the study starts)")
def post_practice(study_id: StudyIdPath, body: PracticeChoiceIn, request: Request,
                  session: SessionDep, settings: SettingsDep) -> JSONResponse:
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return JSONResponse({"detail": "no participant: open the study link first"},
                            status_code=status.HTTP_403_FORBIDDEN)
    practice = trial_assets.finish_practice(session, study, participant, body.side,
                                            settings.storage)
    if practice is None:
        raise Conflict("there are no rooms to practise on yet; please come back later")
    edited = (body.side == "left") == practice.edited_on_left
    chosen = "Room A" if body.side == "left" else "Room B"
    other = "Room B" if body.side == "left" else "Room A"
    if not practice.visible:  # never assert a difference that may not be visible
        feedback = "Thank you: you have seen how a trial works."
    elif edited:
        feedback = (f"{chosen} is the edited room: it follows the description, and the other "
                    "room is the unchanged original.")
    else:
        feedback = (f"{chosen} is the unchanged original; {other} is the edited room that "
                    "follows the description.")
    feedback += (" In the study both rooms are edited: look at the parts the description names "
                 "and choose the room that fits it better. This practice answer is not counted.")
    return JSONResponse({"recorded": False, "practice": True,
                         "edited_chosen": bool(edited) if practice.visible else None,
                         "feedback": feedback, "next": f"/study/{study.id}/trial"})


@router.post("/{study_id}/no-webgl", summary="This browser cannot show 3D (recorded, counted)")
def no_webgl(study_id: StudyIdPath, request: Request, session: SessionDep) -> JSONResponse:
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return JSONResponse({"detail": "no participant: open the study link first"},
                            status_code=status.HTTP_403_FORBIDDEN)
    participation.record_no_webgl(session, participant)
    return JSONResponse({"recorded": True})


@router.post("/{study_id}/next", summary="Start the next group after a break")
def next_group(study_id: StudyIdPath, request: Request, session: SessionDep) -> Response:
    study, participant, st = _participant_state(request, session, study_id)
    if participant is None:
        return _to_consent(study)
    if st.kind == "break":
        participation.draw_next_group(session, study, participant)
    return _to_trial(study)


@router.post("/{study_id}/choice", summary="Record the choice of one trial (idempotent)")
def post_choice(study_id: StudyIdPath, body: ChoiceIn, request: Request, session: SessionDep) -> JSONResponse:
    study, participant = _study_and_participant(request, session, study_id)
    if participant is None:
        return JSONResponse({"detail": "no participant: open the study link first"},
                            status_code=status.HTTP_403_FORBIDDEN)
    if study.status == "closed" and not participant.is_preview:
        raise Gone("this study is closed and takes no more answers")
    choice, created = participation.record_choice(session, participant, body.trial, body.side,
                                                  body.response_ms)
    return JSONResponse({"recorded": True, "duplicate": not created, "side": choice.side,
                         "next": f"/study/{study.id}/trial"},
                        status_code=status.HTTP_201_CREATED if created else status.HTTP_200_OK)


@router.get("/{study_id}/asset/{token}.glb", summary="A mesh for the viewer (GLB)",
                        response_class=Response)
def asset(study_id: StudyIdPath, token: str, request: Request, session: SessionDep,
          settings: SettingsDep) -> Response:
    """One of the participant's per-trial mesh names. Sent uncompressed and with no validator
    (ETag, Last-Modified): the size on the wire then follows from the geometry alone, never from
    how well a condition's colours compress or when its cache file was built."""
    study = studies.get_study(session, study_id)
    participant = _participant(request, session, study)
    source = None
    if participant is not None:
        source = participation.trial_asset(session, participant, token)
    if source is None:
        raise NotFound("no such asset")
    storage = settings.storage
    key = assets.asset_file(session, study, source, storage)
    # The cache holds the GLB gzipped. It is inflated in chunks into a spooled temporary file
    # (memory for small meshes, the local disk for large ones) so that the response carries
    # its Content-Length without the mesh ever being held whole in memory.
    glb = tempfile.SpooledTemporaryFile(max_size=16 * 1024 * 1024)
    try:
        with open_gz(storage, key) as raw, gzip.GzipFile(fileobj=raw, mode="rb") as gz:
            shutil.copyfileobj(gz, glb, 1024 * 1024)
        size = glb.tell()
        glb.seek(0)
    except BaseException:
        glb.close()
        raise

    def chunks():
        while chunk := glb.read(1024 * 1024):
            yield chunk

    return StreamingResponse(chunks(), media_type="model/gltf-binary",
                             headers={"Cache-Control": "private, max-age=86400",
                                      "Content-Length": str(size)},
                             background=BackgroundTask(glb.close))


# Light trials: identical headers for every payload of one kind, no validator (ETag,
# Last-Modified) that would tell when a cache file was built, cacheable by the browser.
_PAYLOAD_HEADERS = {"Cache-Control": "private, max-age=86400, immutable"}


@router.get("/{study_id}/room/{name}.glb", summary="A room's geometry for the viewer (GLB)",
            response_class=Response)
def room(study_id: StudyIdPath, name: str, request: Request, session: SessionDep,
         settings: SettingsDep) -> Response:
    """The room of one of the participant's scenes, with the original's colours: the same file
    for every condition of that scene, sent gzip-compressed to a browser that takes it."""
    from server.core.viewer_mesh import accepts_gzip

    study = studies.get_study(session, study_id)
    participant = _participant(request, session, study)
    source = None
    if participant is not None:
        source = trial_assets.room_asset(session, participant, name, None)
        if source is None:
            practice = trial_assets.practice_for(session, study, participant, settings.storage)
            source = trial_assets.room_asset(session, participant, name,
                                             practice.pair if practice else None)
    if source is None:
        raise NotFound("no such room")
    key = assets.asset_file(session, study, source, settings.storage, light=True)
    with settings.storage.open(key) as raw:
        body = raw.read()
    headers = {**_PAYLOAD_HEADERS, "Vary": "Accept-Encoding"}
    if accepts_gzip(request.headers.get("accept-encoding", "")):
        headers["Content-Encoding"] = "gzip"
    else:
        body = gzip.decompress(body)
    return Response(body, media_type="model/gltf-binary", headers=headers)


@router.get("/{study_id}/colors/{name}.bin", summary="A room's colours for one trial side",
            response_class=Response)
def colors(study_id: StudyIdPath, name: str, request: Request, session: SessionDep,
           settings: SettingsDep) -> Response:
    """3 bytes per vertex of the room (8-bit sRGB): one length per scene whatever the condition,
    sent as it is (a compressed length would depend on the colours)."""
    study = studies.get_study(session, study_id)
    participant = _participant(request, session, study)
    body = None
    if participant is not None:
        source = participation.trial_asset(session, participant, name)
        if source is not None:
            body = trial_assets.colors_bytes(session, study, source, settings.storage)
        else:
            body = trial_assets.practice_colors(session, study, participant, name,
                                                settings.storage)
    if body is None:
        raise NotFound("no such asset")
    return Response(body, media_type="application/octet-stream",
                    headers={**_PAYLOAD_HEADERS, "Content-Encoding": "identity"})


cap_router_bodies(router.routes, PARTICIPANT_BODY_LIMIT)
