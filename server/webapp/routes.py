"""The researchers' web app under ``/app``: server-rendered pages over the job service.

``mount(app)`` adds everything to a FastAPI app: the static files (``/app/static`` from
``server/webapp/static``, ``/app/shared`` from the repository's ``static/shared``, three.js under
``/app/vendor/three/{build,jsm}`` by ``server.core.threejs``), three exception handlers (sign-in
required, a service error shown as the error page, CSRF refused) and ``router``. Pages need the
session cookie (else a redirect to ``/app/login``); every POST needs the session and its CSRF token
(else 403). The data endpoints the scripts fetch answer 401 JSON when signed out.
"""
from __future__ import annotations

import base64
import hashlib
import logging
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import quote

from fastapi import APIRouter, FastAPI, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles

from server.core.pages import page_templates
from server.core.threejs import SHARED_STATIC_DIR, mount_three
from server.webapp import auth, geometry, presenters
from server.webapp import services_adapter as svc
from server.webapp.services_adapter import ServiceError, SessionDep, SettingsDep

log = logging.getLogger("lasst.webapp")

HERE = Path(__file__).resolve().parent
STATIC_DIR = HERE / "static"
TEMPLATES = page_templates(HERE / "templates")
DOWNLOADS = {  # file name (one of RESULT_FILES) -> what the job page calls it
    "result.obj": "Restyled mesh (OBJ, vertex colours)",
    "result.glb": "Restyled mesh (GLB, for Blender, Unity or a web viewer)",
    "result.ply": "Restyled mesh (PLY, vertex colours)",
    "before.png": "Before (PNG)",
    "after.png": "After (PNG)",
    "report.json": "Run report (JSON)",
}
ATTACHMENTS = (".obj", ".glb", ".ply", ".json")  # downloaded rather than shown


IMPORT_MAP = ('{"imports": {"three": "/app/vendor/three/build/three.module.js", '
              '"three/addons/": "/app/vendor/three/jsm/"}}')
# Scripts only from this server; the one inline script (the import map) allowed by its hash.
CSP = "; ".join([
    "default-src 'self'",
    "script-src 'self' 'sha256-%s'" % base64.b64encode(hashlib.sha256(IMPORT_MAP.encode()).digest()).decode(),
    "style-src 'self' 'unsafe-inline'",
    "img-src 'self' data:",
    "object-src 'none'",
    "base-uri 'none'",
    "form-action 'self'",
    "frame-ancestors 'none'",
])


class SignInRequired(Exception):
    """No valid session cookie; pages redirect to the sign-in, data endpoints answer 401."""

    def __init__(self, page: bool) -> None:
        super().__init__("sign in first")
        self.page = page


router = APIRouter(prefix="/app", include_in_schema=False)


# --- session helpers -----------------------------------------------------------------------------
def _token(settings) -> str:
    return svc.api_token(settings)


def _session(request: Request, settings) -> auth.AppSession | None:
    return auth.read_session(request.cookies.get(auth.SESSION_COOKIE), _token(settings))


def _signed_in(request: Request, settings, page: bool = True) -> auth.AppSession:
    sess = _session(request, settings)
    if sess is None:
        raise SignInRequired(page)
    return sess


def _post_guard(request: Request, settings, given: str | None) -> auth.AppSession:
    """A state-changing request: a valid session and its CSRF token, else CsrfError (403)."""
    sess = _session(request, settings)
    if sess is None:
        raise auth.CsrfError("you are signed out; sign in and try again")
    auth.check_csrf(auth.csrf_token(_token(settings), sess), given)
    return sess


def _secure(request: Request) -> bool:
    return request.url.scheme == "https"


def _no_store(resp: Response) -> Response:
    resp.headers["Cache-Control"] = "no-store"
    resp.headers["Referrer-Policy"] = "same-origin"
    resp.headers["X-Frame-Options"] = "DENY"
    resp.headers["X-Content-Type-Options"] = "nosniff"
    resp.headers["Content-Security-Policy"] = CSP
    return resp


def _page(request: Request, name: str, settings, sess: auth.AppSession | None,
          status_code: int = 200, **ctx: Any) -> HTMLResponse:
    csrf = auth.csrf_token(_token(settings), sess) if sess is not None else ""
    resp = TEMPLATES.TemplateResponse(
        request, name, {"csrf": csrf, "signed_in": sess is not None, "import_map": IMPORT_MAP, **ctx},
        status_code=status_code)
    return _no_store(resp)


class ShownAsPage(Exception):
    """A service error met while building a page or running a button: the error page answers."""

    def __init__(self, error: ServiceError, settings, sess: auth.AppSession) -> None:
        super().__init__(error.detail)
        self.error, self.settings, self.sess = error, settings, sess


@contextmanager
def _errors_as_page(settings, sess: auth.AppSession) -> Iterator[auth.AppSession]:
    """``with _errors_as_page(settings, sess) as sess:``: a :class:`ServiceError` raised in the
    body shows the error page with its status (the data endpoints let it through, to the API's
    JSON answer)."""
    try:
        yield sess
    except ServiceError as exc:
        raise ShownAsPage(exc, settings, sess) from exc


def _see_other(url: str) -> RedirectResponse:
    return RedirectResponse(url, status_code=status.HTTP_303_SEE_OTHER)


async def _button(request: Request, settings, where: Callable[[Any], str], action: Callable,
                  *args: Any) -> Response:
    """A button's POST: the signed-in user whose form carries the CSRF token runs
    ``action(*args)``, then goes to ``where(result)``; a service error shows the error page."""
    form = await request.form()
    sess = _post_guard(request, settings, _field(form, auth.CSRF_FIELD))
    with _errors_as_page(settings, sess):
        result = await run_in_threadpool(action, *args)
    return _see_other(where(result))


def _wants_json(request: Request) -> bool:
    return "application/json" in request.headers.get("accept", "")


# --- sign-in -------------------------------------------------------------------------------------
@router.get("", include_in_schema=False)
@router.get("/", include_in_schema=False)
def home() -> RedirectResponse:
    return _see_other("/app/scenes")


def _login_page(request: Request, settings, next_path: str, error: str | None = None,
                status_code: int = 200) -> HTMLResponse:
    nonce = auth.new_nonce()
    resp = _page(request, "login.html", settings, None, status_code=status_code,
                 title="Sign in", login_csrf=auth.login_csrf_token(_token(settings), nonce),
                 next_path=next_path, error=error)
    resp.set_cookie(auth.LOGIN_COOKIE, nonce, max_age=auth.LOGIN_MAX_AGE_S, path=auth.COOKIE_PATH,
                    httponly=True, samesite="strict", secure=_secure(request))
    return resp


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, settings: SettingsDep, next: str | None = None) -> Response:
    if _session(request, settings) is not None:
        return _see_other(auth.safe_next(next))
    return _login_page(request, settings, auth.safe_next(next))


@router.post("/login")
async def login(request: Request, settings: SettingsDep) -> Response:
    form = await request.form()
    nonce = request.cookies.get(auth.LOGIN_COOKIE) or ""
    token = _token(settings)
    next_path = auth.safe_next(str(form.get("next") or ""))
    auth.check_csrf(auth.login_csrf_token(token, nonce) if nonce else "", _field(form, auth.CSRF_FIELD))
    given = _field(form, "token") or ""
    if not auth.token_matches(given, token):
        log.info("web app: a sign-in with a wrong token was refused")
        return _login_page(request, settings, next_path, status_code=401,
                           error="That is not this server's API token. Copy it from the output "
                                 "of `lasst serve` or from LASST_API_TOKEN.")
    _sess, cookie = auth.issue_session(token)
    resp = _see_other(next_path)
    resp.set_cookie(auth.SESSION_COOKIE, cookie, max_age=auth.SESSION_MAX_AGE_S,
                    path=auth.COOKIE_PATH, httponly=True, samesite="strict", secure=_secure(request))
    resp.delete_cookie(auth.LOGIN_COOKIE, path=auth.COOKIE_PATH)
    return resp


@router.post("/logout")
async def logout(request: Request, settings: SettingsDep) -> Response:
    form = await request.form()
    _post_guard(request, settings, _field(form, auth.CSRF_FIELD))
    resp = _see_other("/app/login")
    resp.delete_cookie(auth.SESSION_COOKIE, path=auth.COOKIE_PATH, httponly=True, samesite="strict")
    return resp


def _field(form, name: str) -> str | None:
    v = form.get(name)
    return v if isinstance(v, str) else None


# --- scenes --------------------------------------------------------------------------------------
@router.get("/scenes", response_class=HTMLResponse)
def scenes_page(request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    sess = _signed_in(request, settings)
    scenes, total = svc.list_scenes(session)
    return _page(request, "scenes.html", settings, sess, title="Scenes",
                 scenes=[presenters.scene_row(s) for s in scenes], total=total,
                 max_upload_mb=settings.max_upload_mb)


@router.post("/scenes")
async def upload_scene(request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    """The upload form (multipart, streamed): JSON for the page's script, a redirect otherwise."""
    sess = _session(request, settings)
    if sess is None:
        raise auth.CsrfError("you are signed out; sign in and try again")
    expected = auth.csrf_token(_token(settings), sess)
    header = request.headers.get(auth.CSRF_HEADER)
    if header is not None:
        auth.check_csrf(expected, header)

    checked = header is not None

    def check_fields(fields: dict[str, str]) -> None:
        nonlocal checked
        if header is None:
            auth.check_csrf(expected, fields.get(auth.CSRF_FIELD))
            checked = True

    try:
        scene = await svc.upload_scene(request, session, settings, check_fields)
    except ServiceError as exc:
        if not checked:  # a body that did not even parse has not shown its CSRF token either
            raise auth.CsrfError("the form's security token is missing or out of date; reload "
                                 "the page and try again") from None
        if _wants_json(request):
            return JSONResponse({"detail": exc.detail}, status_code=exc.status_code)
        scenes, total = await run_in_threadpool(svc.list_scenes, session)
        return _page(request, "scenes.html", settings, sess, status_code=exc.status_code,
                     title="Scenes", scenes=[presenters.scene_row(s) for s in scenes],
                     total=total, max_upload_mb=settings.max_upload_mb, upload_error=exc.detail)
    url = f"/app/scenes/{scene.id}"
    if _wants_json(request):
        return JSONResponse({"id": scene.id, "url": url, "name": scene.name},
                            status_code=status.HTTP_201_CREATED)
    return _see_other(url)


def _new_job_defaults() -> dict[str, Any]:
    return {"iterations": presenters.default_iterations(), "seed": presenters.default_seed(),
            "rows": [], "options": ""}


def _scene_page(request: Request, settings, session, sess, scene_id: str, status_code: int = 200,
                form: dict[str, Any] | None = None, job_error: str | None = None) -> HTMLResponse:
    with _errors_as_page(settings, sess):
        scene = svc.get_scene(session, scene_id)
    jobs, _ = svc.list_jobs(session, scene_id=scene.id)
    legend = presenters.legend(scene.categories)
    predicted = presenters.legend(scene.predicted_categories or [])
    form = form or _new_job_defaults()
    if not form["rows"]:
        form["rows"] = [{"category": c["name"], "prompt": ""} for c in legend[:2]] or \
            [{"category": "", "prompt": ""}]
    config = {"mesh": f"/app/scenes/{scene.id}/mesh.bin",
              "legend": {str(c["id"]): {"name": c["name"], "color": c["color"]} for c in legend}}
    return _page(request, "scene.html", settings, sess, status_code=status_code,
                 title=scene.name or "Scene", scene=presenters.scene_row(scene), raw=scene,
                 legend=legend, predicted=predicted, config=config,
                 choices=presenters.method_choices(), form=form, job_error=job_error,
                 idempotency_key=str(uuid.uuid4()), max_iterations=svc.max_iterations(settings),
                 jobs=[presenters.job_row(j, {scene.id: scene}) for j in jobs])


@router.get("/scenes/{scene_id}", response_class=HTMLResponse)
def scene_page(scene_id: str, request: Request, settings: SettingsDep,
               session: SessionDep) -> Response:
    sess = _signed_in(request, settings)
    return _scene_page(request, settings, session, sess, scene_id)


_MESH_CACHE: dict[tuple[str, int], bytes] = {}  # a few recent scenes, oldest dropped first


def _scene_mesh_bytes(settings, scene) -> bytes:
    key = (scene.id, svc.scene_mesh_size(settings, scene))
    cached = _MESH_CACHE.get(key)
    if cached is None:
        loaded = svc.load_scene(settings, scene)
        cached = geometry.gzipped(geometry.pack_mesh(loaded.vertices, loaded.faces, loaded.colors,
                                                     loaded.labels))
        _MESH_CACHE[key] = cached
        while len(_MESH_CACHE) > 8:
            _MESH_CACHE.pop(next(iter(_MESH_CACHE)))
    return cached


def _binary(request: Request, gz: bytes) -> Response:
    import gzip as _gzip

    headers = {"Cache-Control": "private, max-age=3600", "Vary": "Accept-Encoding"}
    if "gzip" in request.headers.get("accept-encoding", "").lower():
        return Response(gz, media_type="application/octet-stream",
                        headers={**headers, "Content-Encoding": "gzip"})
    return Response(_gzip.decompress(gz), media_type="application/octet-stream", headers=headers)


@router.get("/scenes/{scene_id}/mesh.bin")
def scene_mesh(scene_id: str, request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    """Positions, colours, labels and faces of a scene (format: ``server.webapp.geometry``)."""
    _signed_in(request, settings, page=False)
    scene = svc.get_scene(session, scene_id)
    return _binary(request, _scene_mesh_bytes(settings, scene))


def _shown_form(form) -> dict[str, Any]:
    """The new-job form's values, to show again when the job is refused."""
    categories = [v for v in form.getlist("category") if isinstance(v, str)]
    prompts = [v for v in form.getlist("prompt") if isinstance(v, str)]
    shown: dict[str, Any] = {"rows": [{"category": c, "prompt": p} for c, p in zip(categories, prompts)],
                             "iterations": _field(form, "iterations") or "",
                             "seed": _field(form, "seed") or "", "options": _field(form, "options") or ""}
    for ch in presenters.method_choices():
        shown[ch.name] = _field(form, ch.name) or ch.default
    return shown


def _job_body(shown: dict[str, Any]) -> dict[str, Any]:
    """The ``POST /jobs`` body the form asks for; ValueError with one sentence."""
    filled = [r for r in shown["rows"] if r["category"].strip() or r["prompt"].strip()]
    if not filled:
        raise ValueError("give at least one category and its prompt")
    out: dict[str, str] = {}
    for r in filled:
        cat, prompt = r["category"].strip(), r["prompt"].strip()
        if not cat:
            raise ValueError(f"choose a category for the prompt {prompt!r}")
        if not prompt:
            raise ValueError(f"write a prompt for {cat}")
        if cat in out:
            raise ValueError(f"category {cat!r} is chosen more than once")
        out[cat] = prompt
    body: dict[str, Any] = {"prompts": out, "options": presenters.parse_options(shown["options"])}
    for ch in presenters.method_choices():
        body[ch.name] = shown[ch.name]
    for name in ("iterations", "seed"):
        text = str(shown[name]).strip()
        if text:
            try:
                body[name] = int(text)
            except ValueError:
                raise ValueError(f"{name} must be a whole number, got {text!r}") from None
    return body


def _validation_sentence(exc: Exception) -> str:
    errors = getattr(exc, "errors", None)
    if callable(errors):
        parts = []
        for err in errors():
            loc = ".".join(str(x) for x in err.get("loc", ()))
            msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
            parts.append(f"{loc}: {msg}" if loc else msg)
        return "; ".join(parts)
    return str(exc)


@router.post("/scenes/{scene_id}/jobs")
async def create_job(scene_id: str, request: Request, settings: SettingsDep,
                     session: SessionDep) -> Response:
    """The new-job form, submitted through the same service function as ``POST /jobs``."""
    form = await request.form()
    sess = _post_guard(request, settings, _field(form, auth.CSRF_FIELD))
    shown = _shown_form(form)
    try:
        body = _job_body(shown)
        body["scene_id"] = scene_id
        request_body = svc.job_request(body)
        key = (_field(form, "idempotency_key") or "").strip() or None
        job = await run_in_threadpool(svc.submit_job, session, settings, request_body, key)
    except ServiceError as exc:
        return await run_in_threadpool(_scene_page, request, settings, session, sess, scene_id,
                                       exc.status_code, shown, exc.detail)
    except ValueError as exc:  # pydantic's ValidationError included
        return await run_in_threadpool(_scene_page, request, settings, session, sess, scene_id,
                                       422, shown, _validation_sentence(exc))
    return _see_other(f"/app/jobs/{job.id}")


# --- jobs ----------------------------------------------------------------------------------------
@router.get("/jobs", response_class=HTMLResponse)
def jobs_page(request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    sess = _signed_in(request, settings)
    jobs, total = svc.list_jobs(session)
    scenes = {}
    for j in jobs:
        if j.scene_id not in scenes:
            try:
                scenes[j.scene_id] = svc.get_scene(session, j.scene_id)
            except ServiceError:
                pass
    return _page(request, "jobs.html", settings, sess, title="Jobs", total=total,
                 jobs=[presenters.job_row(j, scenes) for j in jobs])


@router.get("/jobs/progress.json")
def jobs_progress(request: Request, settings: SettingsDep, session: SessionDep,
                  ids: str = "") -> JSONResponse:
    """Progress of the given jobs (comma-separated ids, at most 200), polled by the pages."""
    _signed_in(request, settings, page=False)
    wanted = [i for i in ids.split(",") if i][:200]
    out = []
    for job_id in wanted:
        try:
            out.append(presenters.progress(svc.get_job(session, job_id)))
        except ServiceError:
            out.append({"id": job_id, "missing": True})
    return JSONResponse({"jobs": out}, headers={"Cache-Control": "no-store"})


@router.get("/jobs/{job_id}", response_class=HTMLResponse)
def job_page(job_id: str, request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    with _errors_as_page(settings, _signed_in(request, settings)) as sess:
        job = svc.get_job(session, job_id)
        scene = svc.get_scene(session, job.scene_id)
    report = None
    downloads = []
    if job.status == "succeeded":
        try:
            report = svc.read_report(settings, job)
        except ServiceError:
            report = None
        downloads = [{"name": n, "label": label, "url": f"/app/jobs/{job.id}/files/{n}"}
                     for n, label in DOWNLOADS.items() if n in svc.RESULT_FILES]
    config = {"job": job.id, "mesh": f"/app/scenes/{scene.id}/mesh.bin",
              "colors": f"/app/jobs/{job.id}/colors.bin" if job.status == "succeeded" else None,
              "progress": f"/app/jobs/progress.json?ids={job.id}"}
    return _page(request, "job.html", settings, sess, title=f"Job {job.id[:8]}",
                 job=presenters.job_row(job, {scene.id: scene}), raw=job,
                 scene=presenters.scene_row(scene), report=presenters.report_rows(report),
                 settings_rows=presenters.settings_rows(job), downloads=downloads, config=config,
                 clip_score=job.clip_score)


@router.post("/jobs/{job_id}/cancel")
async def cancel_job(job_id: str, request: Request, settings: SettingsDep,
                     session: SessionDep) -> Response:
    form = await request.form()
    back = auth.safe_next(_field(form, "back") or f"/app/jobs/{job_id}")
    return await _button(request, settings, lambda _: back, svc.cancel_job, session, job_id)


@router.get("/jobs/{job_id}/colors.bin")
def job_colors(job_id: str, request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    """The result's vertex colours, in its scene's vertex order (format: ``server.webapp.geometry``)."""
    from lasst.scene import read_obj_colors

    _signed_in(request, settings, page=False)
    job = svc.get_job(session, job_id)
    with svc.result_local_copy(settings, job, "result.obj") as path:
        colors = read_obj_colors(path)
    return _binary(request, geometry.gzipped(geometry.pack_colors(colors)))


@router.get("/jobs/{job_id}/files/{name}")
def job_file(job_id: str, name: str, request: Request, settings: SettingsDep,
             session: SessionDep) -> Response:
    _signed_in(request, settings, page=False)
    if name not in DOWNLOADS:
        return JSONResponse({"detail": f"no result file called {name!r}"}, status_code=404)
    job = svc.get_job(session, job_id)
    attach = f"{job.id}-{name}" if Path(name).suffix in ATTACHMENTS else None
    return svc.result_response(settings, job, name, filename=attach,
                               headers={"Cache-Control": "private, no-cache"})


# --- wiring --------------------------------------------------------------------------------------
async def _sign_in_required(request: Request, exc: SignInRequired) -> Response:
    if exc.page:
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        return _see_other(f"/app/login?next={quote(auth.safe_next(target), safe='/')}")
    return JSONResponse({"detail": "sign in first: open /app/login"}, status_code=401)


async def _shown_as_page(request: Request, exc: ShownAsPage) -> Response:
    return _page(request, "error.html", exc.settings, exc.sess, status_code=exc.error.status_code,
                 title="Not available", message=exc.error.detail)


async def _csrf_refused(request: Request, exc: auth.CsrfError) -> Response:
    if _wants_json(request):
        return JSONResponse({"detail": str(exc)}, status_code=403)
    return _page(request, "error.html", None, None, status_code=403, title="Refused",
                 message=str(exc))


def mount(app: FastAPI) -> None:
    """Add the web app to ``app``: static files, three.js, its three error handlers, the router."""
    app.mount("/app/static", StaticFiles(directory=str(STATIC_DIR)), name="app-static")
    app.mount("/app/shared", StaticFiles(directory=str(SHARED_STATIC_DIR)),
              name="app-shared")
    mount_three(app, "/app/vendor/three", "app-three", "the web app's 3D views")
    app.add_exception_handler(SignInRequired, _sign_in_required)
    app.add_exception_handler(ShownAsPage, _shown_as_page)
    app.add_exception_handler(auth.CsrfError, _csrf_refused)
    app.include_router(router)


__all__ = ["mount", "router"]


# --- experiments and studies ---------------------------------------------------------------------
# The same service functions as /experiments and /studies (through the adapter); the pictures and
# CSVs are served here, under the session cookie, never by linking the bearer-token API.
def _experiment_summary(view: dict[str, Any]) -> dict[str, Any]:
    """What the pages and their polling script show of an experiment's view."""
    n = max(1, view["jobs"])
    done = sum(v["iterations_done"] for v in view["variants"])
    total = sum(v["iterations_total"] for v in view["variants"])
    counts = {s: c for s, c in view["counts"].items() if c}
    return {
        "id": view["id"], "name": view["name"], "status": view["status"],
        "status_text": presenters.STATUS_TEXT.get(view["status"], view["status"]),
        "jobs": view["jobs"], "reused": view["reused"], "study_id": view["study_id"],
        "counts": counts,
        "counts_text": ", ".join(f"{c} {presenters.STATUS_TEXT.get(s, s).lower()}"
                                 for s, c in counts.items()) or "no jobs",
        "percent": round(100 * done / total) if total else (100 if view["jobs"] else 0),
        "finished_share": sum(c for s, c in view["counts"].items()
                              if s in ("succeeded", "failed", "cancelled")) / n,
        "eta_text": ("about " + presenters.duration_text(view["eta_seconds"])
                     if view["eta_seconds"] is not None and view["status"] in ("queued", "running")
                     else ("measured once a job has run" if view["status"] in ("queued", "running")
                           else "finished")),
        "terminal": view["status"] not in ("queued", "running"),
        "variants": [{"variant": v["variant"], "jobs": v["jobs"],
                      "percent": round(100 * v["progress"]),
                      "text": f'{v["iterations_done"]} of {v["iterations_total"]} iterations'}
                     for v in view["variants"]],
        "cells": [{**c, "status_text": presenters.STATUS_TEXT.get(c["status"], c["status"])}
                  for c in view["cells"]],
        "failures": view["failures"],
    }


def _grid(view: dict[str, Any]) -> dict[str, Any]:
    """Runs x variants; each grid cell holds that run's and variant's cells (one per seed)."""
    runs: list[int] = []
    variants = [v["variant"] for v in view["variants"]]
    table: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for c in view["cells"]:
        if c["run"] not in runs:
            runs.append(c["run"])
        table.setdefault((c["run"], c["variant"]), []).append(c)
    return {"runs": runs, "variants": variants,
            "rows": [{"run": r, "cells": [table.get((r, v), []) for v in variants]} for r in runs]}


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None or x == "":
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


TABLE2_SHOWN = (("variant", "Variant"), ("dataset", "Dataset"), ("n_runs", "Runs"),
                ("clip_score_eval_mean", "CLIP score (mean)"), ("clip_score_eval_sd", "CLIP score (sd)"),
                ("optimize_seconds_mean", "Seconds (mean)"))


@router.get("/experiments", response_class=HTMLResponse)
def experiments_page(request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    sess = _signed_in(request, settings)
    views, total = svc.list_experiments(session)
    return _page(request, "experiments.html", settings, sess, title="Experiments",
                 experiments=[_experiment_summary(v) for v in views], total=total)


@router.get("/experiments/{experiment_id}", response_class=HTMLResponse)
def experiment_page(experiment_id: str, request: Request, settings: SettingsDep,
                    session: SessionDep) -> Response:
    with _errors_as_page(settings, _signed_in(request, settings)) as sess:
        view = svc.experiment_view(session, experiment_id)
        _exp, rows, _records, body = svc.experiment_tables(session, settings, experiment_id)
    table2 = [[_fmt(r.get(k)) for k, _ in TABLE2_SHOWN] for r in rows]
    summary = _experiment_summary(view)
    return _page(request, "experiment.html", settings, sess, title=view["name"],
                 exp=summary, grid=_grid(summary), table2=table2,
                 table2_head=[label for _, label in TABLE2_SHOWN],
                 table_failures=body.get("failures", []), skipped=view["skipped"],
                 config={"status": f"/app/experiments/{view['id']}/status.json"})


@router.get("/experiments/{experiment_id}/status.json")
def experiment_status(experiment_id: str, request: Request, settings: SettingsDep,
                      session: SessionDep) -> JSONResponse:
    """The experiment's counts, progress and cells, polled by its page."""
    _signed_in(request, settings, page=False)
    view = svc.experiment_view(session, experiment_id)
    return JSONResponse(_experiment_summary(view), headers={"Cache-Control": "no-store"})


def _experiment_tables(request: Request, settings, session, experiment_id: str):
    """The signed-in user's experiment with its Table 2 rows, for the download routes."""
    _signed_in(request, settings, page=False)
    return svc.experiment_tables(session, settings, experiment_id)


def _download(text: str, filename: str) -> Response:
    return Response(text, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{filename}"',
                             "Cache-Control": "private, no-cache"})


@router.get("/experiments/{experiment_id}/table2.png")
def experiment_table2_png(experiment_id: str, request: Request, settings: SettingsDep,
                          session: SessionDep) -> Response:
    exp, rows, _, _ = _experiment_tables(request, settings, session, experiment_id)
    return Response(svc.experiment_table2_png(rows, exp.name), media_type="image/png",
                    headers={"Cache-Control": "private, no-cache"})


@router.get("/experiments/{experiment_id}/table2.csv")
def experiment_table2_csv(experiment_id: str, request: Request, settings: SettingsDep,
                          session: SessionDep) -> Response:
    exp, rows, _, _ = _experiment_tables(request, settings, session, experiment_id)
    return _download(svc.experiment_table2_csv(rows), f"experiment-{exp.id}-table2.csv")


@router.get("/experiments/{experiment_id}/runs.csv")
def experiment_runs_csv(experiment_id: str, request: Request, settings: SettingsDep,
                        session: SessionDep) -> Response:
    exp, _, records, _ = _experiment_tables(request, settings, session, experiment_id)
    return _download(svc.experiment_runs_csv(records), f"experiment-{exp.id}-runs.csv")


@router.post("/experiments/{experiment_id}/study")
async def experiment_study(experiment_id: str, request: Request, settings: SettingsDep,
                           session: SessionDep) -> Response:
    """The "Create the study" button: ``POST /experiments/{id}/study`` with its defaults."""
    return await _button(request, settings, lambda made: f"/app/studies/{made[0].id}",
                         svc.study_from_experiment, session, settings, experiment_id)


@router.post("/experiments/{experiment_id}/cancel")
async def experiment_cancel(experiment_id: str, request: Request, settings: SettingsDep,
                            session: SessionDep) -> Response:
    return await _button(request, settings, lambda _: f"/app/experiments/{experiment_id}",
                         svc.cancel_experiment, session, experiment_id)


def _pct(x: Any) -> str:
    return "–" if x is None else f"{100 * x:.0f}%"


def _study_summary(session, study) -> dict[str, Any]:
    """Participants, choices per pair and Table 1 of a study, as its page and script show them."""
    detail = svc.study_detail(session, study)
    res = svc.study_results(session, study)
    people = detail["participants"]
    table1 = []
    for row in res["table"]:
        for col in res["columns"]:
            c = row["cells"][col]
            table1.append({"comparison": row["comparison"], "dataset": col, "n": c["n"],
                           "k": c["k"], "rate": _pct(c["rate_a"]),
                           "ci": (f'{_pct(c["ci_low"])} – {_pct(c["ci_high"])}'
                                  if c["ci_low"] is not None else "–"),
                           "p": _fmt(c["p_value"], 3)})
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
def studies_page(request: Request, settings: SettingsDep, session: SessionDep) -> Response:
    sess = _signed_in(request, settings)
    rows = []
    for d in svc.list_studies(session):
        people = d["participants"]
        rows.append({"id": d["id"], "name": d["name"], "status": d["status"],
                     "pairs": len(d["pairs"]), "started": len(people),
                     "finished": sum(1 for p in people if p["finished"]), "choices": d["choices"]})
    return _page(request, "studies.html", settings, sess, title="Studies", studies=rows)


@router.get("/studies/{study_id}", response_class=HTMLResponse)
def study_page(study_id: str, request: Request, settings: SettingsDep,
               session: SessionDep) -> Response:
    with _errors_as_page(settings, _signed_in(request, settings)) as sess:
        study = svc.get_study(session, study_id)
    summary = _study_summary(session, study)
    return _page(request, "study.html", settings, sess, title=summary["name"], study=summary,
                 participant_link=str(request.base_url).rstrip("/") + summary["participant_url"],
                 config={"status": f"/app/studies/{study.id}/status.json",
                         "picture": f"/app/studies/{study.id}/results.png"})


@router.get("/studies/{study_id}/status.json")
def study_status(study_id: str, request: Request, settings: SettingsDep,
                 session: SessionDep) -> JSONResponse:
    """Participants, choices per pair and Table 1, polled by the study page."""
    _signed_in(request, settings, page=False)
    study = svc.get_study(session, study_id)
    return JSONResponse(_study_summary(session, study), headers={"Cache-Control": "no-store"})


@router.get("/studies/{study_id}/results.png")
def study_results_png(study_id: str, request: Request, settings: SettingsDep,
                      session: SessionDep) -> Response:
    _signed_in(request, settings, page=False)
    study = svc.get_study(session, study_id)
    return Response(svc.study_results_png(svc.study_results(session, study)),
                    media_type="image/png", headers={"Cache-Control": "no-store"})


@router.get("/studies/{study_id}/{name}")
def study_csv(study_id: str, name: str, request: Request, settings: SettingsDep,
              session: SessionDep) -> Response:
    _signed_in(request, settings, page=False)
    if name not in ("results.csv", "choices.csv", "participants.csv"):
        return JSONResponse({"detail": f"no study file called {name!r}"}, status_code=404)
    study = svc.get_study(session, study_id)
    if name == "results.csv":
        text = svc.study_results_csv(svc.study_results(session, study))
    elif name == "choices.csv":
        text = svc.study_choices_csv(session, study)
    else:
        text = svc.study_participants_csv(session, study)
    return _download(text, f"study-{study.id}-{name}")
