"""The web app's scene pages: the list with the upload form, one scene with its 3D view (the JSON
API's ``GET /scenes/{id}/mesh.glb`` in ``static/viewer.js``) and the new-job form. The upload and
the job form call the same service functions as ``POST /scenes`` and ``POST /jobs``."""
from __future__ import annotations

import uuid
from typing import Any

from fastapi import APIRouter, Depends, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response

from server.core.deps import Access, AccessDep, RequireAccess, SessionDep, SettingsDep
from server.core.errors import Invalid, ServiceError
from server.core.http import validation_sentence
from server.core.request_guards import streams_body
from server.core.settings import Settings
from server.core.schemas import SceneStored
from server.core import auth
from server.jobs import service as jobs
from server.jobs.schemas import JobCreate
from server.scenes import bundles, service as scenes
from server.scenes.uploads import receive_multipart
from server.webapp import presenters
from server.webapp.pages import errors_as_page, field, page, see_other, wants_json

router = APIRouter()

#: The upload form's own field besides the upload's: where the labels come from (``file``, or
#: ``auto``: the upload's ``labels=auto``); its CSRF token is ``auth.CSRF_FIELD``.
LABELS_SOURCE_FIELD = "labels_source"
#: The upload streams its multipart body itself, so a plain form's CSRF field is checked here.
upload_access = RequireAccess(csrf_in_multipart=True)


def _scenes(session) -> tuple[list[SceneStored], int]:
    return scenes.list_scenes(session, 500, 0, None)


def _scenes_page(request: Request, access: Access, session, settings: Settings,
                 status_code: int = 200, upload_error: str | None = None) -> HTMLResponse:
    rows, total = _scenes(session)
    return page(request, "scenes.html", access, status_code=status_code, title="Scenes",
                scenes=[presenters.scene_row(s) for s in rows], total=total,
                max_upload_mb=settings.max_upload_mb, upload_error=upload_error,
                mesh_accept=",".join(scenes.MESH_FIELD_SUFFIXES),
                side_accept=",".join(bundles.SIDE_SUFFIXES), max_side_files=bundles.MAX_FILES,
                side_field=scenes.SIDE_FILES_FIELD)


@router.get("/scenes", response_class=HTMLResponse)
def scenes_page(request: Request, access: AccessDep, settings: SettingsDep,
                session: SessionDep) -> Response:
    return _scenes_page(request, access, session, settings)


async def _receive_upload(request: Request, access: Access, session, settings: Settings
                          ) -> SceneStored:
    """Stream the multipart upload to disk, check the form's CSRF field when the header did not
    carry it, and create the scene exactly as ``POST /scenes`` does."""
    storage = settings.storage
    try:
        staged = await receive_multipart(
            request, storage.new_staging_dir, settings.max_upload_bytes,
            file_fields=set(scenes.UPLOAD_FILES),
            text_fields=set(scenes.UPLOAD_FIELDS) | {auth.CSRF_FIELD, LABELS_SOURCE_FIELD},
            many_fields=set(scenes.UPLOAD_MANY), max_parts=scenes.MAX_UPLOAD_PARTS + 2)
    except ServiceError:
        if access.csrf_pending:  # a body that did not even parse has not shown its CSRF token
            raise auth.CsrfError("the form's security token is missing or out of date; reload "
                                 "the page and try again") from None
        raise
    try:
        if access.csrf_pending:
            access.check_csrf(staged.fields.get(auth.CSRF_FIELD))
        staged.fields.pop(auth.CSRF_FIELD, None)
        source = staged.fields.pop(LABELS_SOURCE_FIELD, "file")
        for name, f in list(staged.files.items()):
            if name != "mesh" and f.size == 0 and not f.filename:
                del staged.files[name]  # a file input left empty, as a plain form sends it
        for name, parts in staged.many.items():
            parts[:] = [f for f in parts if f.size or f.filename]
        if source == scenes.AUTO_LABELS:
            staged.fields["labels"] = scenes.AUTO_LABELS
        elif source != "file":
            raise Invalid(f"labels come from a file or 'auto', got {source[:40]!r}")
        return await run_in_threadpool(scenes.create_scene_from_upload, session, storage, staged)
    finally:
        staged.cleanup()


@router.post("/scenes")
@streams_body
async def upload_scene(request: Request, settings: SettingsDep, session: SessionDep,
                       access: Access = Depends(upload_access)) -> Response:
    """The upload form (multipart, streamed): JSON for the page's script, a redirect otherwise."""
    try:
        scene = await _receive_upload(request, access, session, settings)
    except ServiceError as exc:
        if wants_json(request):
            return JSONResponse({"detail": exc.detail}, status_code=exc.status_code)
        return await run_in_threadpool(_scenes_page, request, access, session, settings,
                                       exc.status_code, exc.detail)
    url = f"/app/scenes/{scene.id}"
    if wants_json(request):
        return JSONResponse({"id": scene.id, "url": url, "name": scene.name},
                            status_code=status.HTTP_201_CREATED)
    return see_other(url)


def _new_job_defaults() -> dict[str, Any]:
    return {"iterations": presenters.default_iterations(), "seed": presenters.default_seed(),
            "rows": [], "options": ""}


def _method_choices(scene: SceneStored) -> list[presenters.Choice]:
    """The job form's selects, less the masks this scene cannot run: ``predicted`` without
    predicted labels, and only ``none`` (one prompt for the whole room) without any labels."""
    out = []
    for ch in presenters.method_choices():
        if ch.name == "mask":
            keep = tuple(v for v in ch.choices
                         if (v != "predicted" or scene.predicted_categories is not None)
                         and (v == "none" or scene.categories))
            default = ch.default if ch.default in keep else keep[0]
            ch = presenters.Choice(ch.name, ch.label, ch.help, keep, default)
        out.append(ch)
    return out


#: The category a whole-room job (mask ``none`` on an unlabelled scene) is filed under: with
#: mask ``none`` every vertex takes the prompt, so the name only titles the report's row.
WHOLE_ROOM_CATEGORY = "floor"


def _scene_page(request: Request, settings: Settings, session, access: Access, scene_id: str,
                status_code: int = 200, form: dict[str, Any] | None = None,
                job_error: str | None = None) -> HTMLResponse:
    with errors_as_page(access):
        scene = scenes.get_scene(session, scene_id)
        structure = None
        if scene.labels_provenance:
            found = scenes.predicted_structure(session, settings.storage, scene.id)
            structure = presenters.confidence_summary(found["labels"], found["confidence"])
    scene_jobs, _ = jobs.list_jobs(session, 200, 0, None, scene.id)
    legend = presenters.legend(scene.categories)
    predicted = presenters.legend(scene.predicted_categories or [])
    if legend:
        offered = [(c["name"], f"{c['name']} ({c['vertices']:,})") for c in legend]
    else:
        offered = [(WHOLE_ROOM_CATEGORY, "the whole room (mask none)")]
    form = form or _new_job_defaults()
    if not form["rows"]:
        form["rows"] = [{"category": c, "prompt": ""} for c, _ in offered[:2]]
    config = {"mesh": f"/scenes/{scene.id}/mesh.glb",
              "legend": {str(c["id"]): {"name": c["name"], "color": c["color"]} for c in legend}}
    if structure is not None:
        config["structure"] = f"/scenes/{scene.id}/predicted-structure"
        config["low_confidence"] = structure["threshold"]
    return page(request, "scene.html", access, status_code=status_code,
                title=scene.name or "Scene", scene=presenters.scene_row(scene), raw=scene,
                legend=legend, predicted=predicted, config=config, offered=offered,
                structure=structure, percent=presenters.percent,
                warnings=_shown_warnings(scene),
                segmenter_problem=scenes.segmenter_problem(settings.segmenter_model),
                segmenter_model=settings.segmenter_model,
                choices=_method_choices(scene), form=form, job_error=job_error,
                idempotency_key=str(uuid.uuid4()), max_iterations=settings.max_iterations,
                jobs=[presenters.job_row(j, {scene.id: scene}) for j in scene_jobs])


def _shown_warnings(scene: SceneStored) -> list[str]:
    """The upload's warnings, less a loader's "no semantic labels" where the labels were
    predicted (rows stored before the upload dropped it themselves)."""
    if not scene.labels_provenance:
        return list(scene.warnings)
    return [w for w in scene.warnings if scenes.NO_LABELS_WARNING not in w]


@router.get("/scenes/{scene_id}", response_class=HTMLResponse)
def scene_page(scene_id: str, request: Request, access: AccessDep, settings: SettingsDep,
               session: SessionDep) -> Response:
    return _scene_page(request, settings, session, access, scene_id)


def _shown_form(form) -> dict[str, Any]:
    """The new-job form's values, to show again when the job is refused."""
    categories = [v for v in form.getlist("category") if isinstance(v, str)]
    prompts = [v for v in form.getlist("prompt") if isinstance(v, str)]
    shown: dict[str, Any] = {
        "rows": [{"category": c, "prompt": p} for c, p in zip(categories, prompts)],
        "iterations": field(form, "iterations") or "", "seed": field(form, "seed") or "",
        "options": field(form, "options") or ""}
    for ch in presenters.method_choices():
        shown[ch.name] = field(form, ch.name) or ch.default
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


@router.post("/scenes/{scene_id}/jobs")
async def create_job(scene_id: str, request: Request, access: AccessDep, settings: SettingsDep,
                     session: SessionDep) -> Response:
    """The new-job form, submitted through the same service function as ``POST /jobs``."""
    form = await request.form()
    shown = _shown_form(form)
    try:
        body = _job_body(shown)
        body["scene_id"] = scene_id
        request_body = JobCreate(**body)
        key = (field(form, "idempotency_key") or "").strip() or None
        job, _ = await run_in_threadpool(jobs.submit_job, session, settings, request_body, key)
    except ServiceError as exc:
        return await run_in_threadpool(_scene_page, request, settings, session, access, scene_id,
                                       exc.status_code, shown, exc.detail)
    except ValueError as exc:  # pydantic's ValidationError included
        errors = getattr(exc, "errors", None)
        sentence = validation_sentence(errors()) if callable(errors) else str(exc)
        return await run_in_threadpool(_scene_page, request, settings, session, access, scene_id,
                                       422, shown, sentence)
    return see_other(f"/app/jobs/{job.id}")
