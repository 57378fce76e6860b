"""The FastAPI application: ``server.app:app``.

Every endpoint needs ``Authorization: Bearer <token>`` except ``/healthz``, ``/docs`` and
``/openapi.json``. Errors are JSON ``{"detail": "<one sentence>"}``.
"""
from __future__ import annotations

import logging
import threading
import uuid
from contextlib import asynccontextmanager
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, FastAPI, Header, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from server import services
from server.db import get_engine, session_scope
from server.deps import SessionDep, SettingsDep, require_token
from server.schemas import (
    ErrorResponse,
    Health,
    HealthCheck,
    JobCreate,
    JobList,
    JobPublic,
    JobStatus,
    SceneCreate,
    SceneList,
    ScenePublic,
)
from server.services import ServiceError, UploadedFile
from server.settings import get_settings
from server.uploads import receive_multipart

log = logging.getLogger("lasst.server")

ERRORS = {
    400: {"model": ErrorResponse},
    401: {"model": ErrorResponse},
    404: {"model": ErrorResponse},
    409: {"model": ErrorResponse},
    413: {"model": ErrorResponse},
    422: {"model": ErrorResponse},
    503: {"model": ErrorResponse},
}


def _recover_in_background() -> None:
    def run() -> None:
        try:
            settings = get_settings()
            with session_scope() as session:
                sent = services.recover_jobs(session, settings)
            if sent:
                log.info("re-sent %d queued job(s) to the workers", len(sent))
        except Exception as exc:  # noqa: BLE001
            log.warning("startup recovery of queued jobs failed: %s", exc)

    threading.Thread(target=run, name="lasst-recover", daemon=True).start()


def _remove_stale_staging(settings, older_than_s: float = 3600.0) -> None:
    """Uploads a crashed server left half-written (live uploads are younger than this)."""
    import shutil
    import time

    now = time.time()
    for d in settings.uploads_dir.glob("staging-*"):
        try:
            if now - d.stat().st_mtime > older_than_s:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass


@asynccontextmanager
async def lifespan(app: FastAPI):
    settings = get_settings()
    settings.ensure_dirs()
    _remove_stale_staging(settings)
    settings.resolve_api_token(create=True)
    if settings.recover_on_startup:
        _recover_in_background()
    yield


app = FastAPI(
    title="lasst job service",
    version="0.1.0",
    description=(
        "Language-guided semantic style transfer of 3D indoor scenes, as a job service: upload a "
        "labelled room (`POST /scenes`), submit prompts per category (`POST /jobs`), poll the job "
        "and download the restyled OBJ and renders. Send `Authorization: Bearer <token>`."
    ),
    lifespan=lifespan,
)


@app.exception_handler(ServiceError)
async def _service_error(request: Request, exc: ServiceError) -> JSONResponse:
    return JSONResponse(status_code=exc.status_code, content={"detail": exc.detail})


@app.exception_handler(RequestValidationError)
async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err.get("loc", ()) if x not in ("body",))
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return JSONResponse(status_code=422, content={"detail": "; ".join(parts) or "invalid request"})


@app.exception_handler(StarletteHTTPException)
async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    return JSONResponse(
        status_code=exc.status_code,
        content={"detail": exc.detail if isinstance(exc.detail, str) else str(exc.detail)},
        headers=getattr(exc, "headers", None),
    )


# --- health (no token) -------------------------------------------------------------------------
@app.get("/healthz", response_model=Health, tags=["health"], responses={503: {"model": Health}})
def healthz(settings: SettingsDep):
    from sqlalchemy import text

    db = broker = storage = None
    try:
        with get_engine().connect() as conn:
            conn.execute(text("SELECT 1"))
        db = HealthCheck(ok=True)
    except Exception as exc:  # noqa: BLE001
        db = HealthCheck(ok=False, detail=type(exc).__name__)
    try:
        from worker.app import celery_app

        with celery_app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=0, timeout=3)
        broker = HealthCheck(ok=True)
    except Exception as exc:  # noqa: BLE001
        broker = HealthCheck(ok=False, detail=type(exc).__name__)
    try:
        settings.ensure_dirs()
        probe = settings.data_dir / f".health-{uuid.uuid4().hex}"
        probe.write_bytes(b"ok")
        probe.unlink()
        storage = HealthCheck(ok=True)
    except Exception as exc:  # noqa: BLE001
        storage = HealthCheck(ok=False, detail=type(exc).__name__)
    ok = db.ok and broker.ok and storage.ok
    body = Health(status="ok" if ok else "degraded", database=db, broker=broker, storage=storage)
    return JSONResponse(status_code=200 if ok else 503, content=body.model_dump())


api = APIRouter(dependencies=[Depends(require_token)], responses=ERRORS)

# --- scenes --------------------------------------------------------------------------------------
SCENE_UPLOAD_SCHEMA = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["mesh"],
                    "properties": {
                        "mesh": {"type": "string", "format": "binary",
                                 "description": "PLY or OBJ mesh (ScanNet: the _vh_clean_2.ply)"},
                        "labels": {"type": "string", "format": "binary",
                                   "description": "optional: .labels.ply, .txt (one int per line), .npy or SceneNN .xml"},
                        "predicted_labels": {"type": "string", "format": "binary",
                                             "description": "optional: predicted labels (.txt or .npy), used by mask='predicted'"},
                        "dataset": {"type": "string", "enum": ["scannet", "scenenn", "other"],
                                    "default": "other"},
                        "name": {"type": "string", "maxLength": 255},
                    },
                }
            }
        },
    }
}


@api.post(
    "/scenes",
    response_model=ScenePublic,
    status_code=status.HTTP_201_CREATED,
    tags=["scenes"],
    openapi_extra=SCENE_UPLOAD_SCHEMA,
    summary="Upload a labelled mesh",
)
async def create_scene(request: Request, settings: SettingsDep, session: SessionDep):
    """Multipart upload, streamed to disk under `LASST_MAX_UPLOAD_MB`; validated like the CLI."""
    staged = await receive_multipart(
        request,
        settings.uploads_dir,
        settings.max_upload_bytes,
        file_fields={"mesh", "labels", "predicted_labels"},
        text_fields={"dataset", "name"},
    )
    try:
        if "mesh" not in staged.files:
            raise ServiceError(422, "the upload has no 'mesh' file")
        try:
            meta = SceneCreate(
                dataset=staged.fields.get("dataset", "other") or "other",
                name=staged.fields.get("name", ""),
            )
        except ValueError as exc:
            raise ServiceError(422, "dataset must be one of scannet, scenenn, other; name at most 255 characters") from exc

        def files(name: str) -> UploadedFile | None:
            f = staged.files.get(name)
            if f is None:
                return None
            return UploadedFile(path=f.path, filename=f.filename, head=f.head)

        stored = await run_in_threadpool(
            services.create_scene, session, settings, meta, staged.dir,
            files("mesh"), files("labels"), files("predicted_labels"),
        )
    finally:
        staged.cleanup()
    return ScenePublic.from_stored(stored)


@api.get("/scenes", response_model=SceneList, tags=["scenes"])
def list_scenes(
    session: SessionDep,
    dataset: Literal["scannet", "scenenn", "other"] | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0)] = 0,
):
    items, total = services.list_scenes(session, limit, offset, dataset)
    return SceneList(items=[ScenePublic.from_stored(s) for s in items], total=total, limit=limit, offset=offset)


@api.get("/scenes/{scene_id}", response_model=ScenePublic, tags=["scenes"])
def get_scene(scene_id: str, session: SessionDep):
    return ScenePublic.from_stored(services.get_scene(session, scene_id))


# --- jobs ----------------------------------------------------------------------------------------
@api.post("/jobs", response_model=JobPublic, status_code=status.HTTP_202_ACCEPTED, tags=["jobs"])
def create_job(
    body: JobCreate,
    settings: SettingsDep,
    session: SessionDep,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None,
):
    """Queue a stylisation. A retry with the same `Idempotency-Key` returns the same job."""
    job, _ = services.submit_job(session, settings, body, idempotency_key)
    return JobPublic.from_stored(job)


@api.get("/jobs", response_model=JobList, tags=["jobs"])
def list_jobs(
    session: SessionDep,
    status_: Annotated[JobStatus | None, Query(alias="status")] = None,
    scene_id: str | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0)] = 0,
):
    items, total = services.list_jobs(session, limit, offset, status_, scene_id)
    return JobList(items=[JobPublic.from_stored(j) for j in items], total=total, limit=limit, offset=offset)


@api.get("/jobs/{job_id}", response_model=JobPublic, tags=["jobs"])
def get_job(job_id: str, session: SessionDep):
    return JobPublic.from_stored(services.get_job(session, job_id))


@api.post("/jobs/{job_id}/cancel", response_model=JobPublic, tags=["jobs"],
          status_code=status.HTTP_202_ACCEPTED)
def cancel_job(job_id: str, session: SessionDep):
    """A queued job is cancelled at once; a running one stops at its next iteration."""
    return JobPublic.from_stored(services.request_cancel(session, job_id))


MEDIA = {
    "result.obj": "text/plain; charset=utf-8",
    "before.png": "image/png",
    "after.png": "image/png",
    "report.json": "application/json",
}


def _result(job_id: str, name: str, session, settings) -> FileResponse:
    job = services.get_job(session, job_id)
    path = services.result_file(settings, job, name)
    download = f"{job_id}-{name}" if name == "result.obj" else None
    return FileResponse(path, media_type=MEDIA[name], filename=download)


@api.get("/jobs/{job_id}/result.obj", tags=["results"], response_class=FileResponse)
def result_obj(job_id: str, session: SessionDep, settings: SettingsDep):
    """The restyled mesh: `v x y z r g b` lines, the input's vertex order and faces."""
    return _result(job_id, "result.obj", session, settings)


@api.get("/jobs/{job_id}/before.png", tags=["results"], response_class=FileResponse)
def result_before(job_id: str, session: SessionDep, settings: SettingsDep):
    return _result(job_id, "before.png", session, settings)


@api.get("/jobs/{job_id}/after.png", tags=["results"], response_class=FileResponse)
def result_after(job_id: str, session: SessionDep, settings: SettingsDep):
    return _result(job_id, "after.png", session, settings)


@api.get("/jobs/{job_id}/report.json", tags=["results"], response_class=FileResponse)
def result_report(job_id: str, session: SessionDep, settings: SettingsDep):
    return _result(job_id, "report.json", session, settings)


app.include_router(api)


def _mount_study_app(application: FastAPI) -> None:
    """The study toolbox (issue 4) mounts itself when its package provides ``mount(app)``."""
    try:
        import study_app
    except ImportError:
        return
    mount = getattr(study_app, "mount", None)
    if mount is None:
        try:
            from study_app import routes  # type: ignore[attr-defined]
        except ImportError as exc:
            log.warning("the study toolbox is not mounted: %s", exc)
            return
        mount = getattr(routes, "mount", None)
    if callable(mount):
        mount(application)


_mount_study_app(app)
