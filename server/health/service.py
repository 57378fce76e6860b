"""The health checks: database, broker, storage, and the workers' model.

Each probe runs in this module's own threads with a deadline (``DEADLINE_S``), on its own
database connections (no pool), so ``/healthz`` answers within a second even while every
request thread and every pooled connection is busy: a probe that has not answered by then is
reported as not ok ("no answer within …").
"""
from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

from sqlalchemy import create_engine, text
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import Session
from sqlalchemy.pool import NullPool

from server.core.assets import missing_npm_files
from server.core.settings import Settings
from server.health.schemas import Health, HealthCheck, WorkerModel
from server.jobs import workers as worker_registry

#: How long the whole check may take (seconds); each probe gets this much.
DEADLINE_S = 0.8

_executor = ThreadPoolExecutor(max_workers=8, thread_name_prefix="lasst-health")
_engines: dict[str, Engine] = {}
_lock = threading.Lock()


def _engine(url: str) -> Engine:
    """A pool-less engine of its own: the probes never wait for the requests' connections."""
    with _lock:
        engine = _engines.get(url)
        if engine is None:
            backend = make_url(url).get_backend_name()
            args = ({"connect_timeout": 1} if backend == "postgresql" else
                    {"timeout": 1, "check_same_thread": False} if backend == "sqlite" else {})
            engine = _engines[url] = create_engine(url, poolclass=NullPool, connect_args=args)
        return engine


def _database(settings: Settings) -> None:
    with _engine(settings.resolved_database_url).connect() as conn:
        conn.execute(text("SELECT 1"))


def _storage(settings: Settings) -> None:
    storage = settings.storage
    storage.ensure_dirs()
    storage.health_check()


def _workers(settings: Settings) -> tuple[HealthCheck, list[WorkerModel]]:
    """The live workers and whether the model is ready (``server.jobs.workers.model_unready``'s
    rule)."""
    try:
        with Session(_engine(settings.resolved_database_url)) as session:
            rows = worker_registry.live_workers(session, settings)
            workers = [WorkerModel.model_validate(w, from_attributes=True) for w in rows]
            unready = worker_registry.model_unready(rows, settings.clip_model)
    except Exception as exc:  # noqa: BLE001 - the database check reports the cause
        return HealthCheck(ok=False, detail=type(exc).__name__), []
    if unready is not None:
        return HealthCheck(ok=False, detail=unready), workers
    if not any(w.model_status == "loaded" for w in workers):
        state = "is still loading it" if workers else "has reported yet"
        return HealthCheck(ok=False, detail=f"no worker {state}; jobs wait in the queue"), workers
    return HealthCheck(ok=True, detail=", ".join(sorted({w.clip_model for w in workers
                                                         if w.model_status == "loaded"}))), workers


#: The banner's one-line fixes (the web app shows them on every page while they apply).
START_A_WORKER = ("start one on a machine that reaches this database and broker: lasst worker "
                  "(lasst serve starts one itself unless given --no-worker)")


def worker_banner(settings: Settings) -> dict[str, str] | None:
    """What the web app's banner says while no job can run: no live worker at all, or every
    live worker failed to load the CLIP model (``server.jobs.workers.model_unready``'s rule);
    None while some worker has the model or is loading it, and when the database cannot be read
    (the page meets that error itself)."""
    try:
        with Session(_engine(settings.resolved_database_url)) as session:
            rows = worker_registry.live_workers(session, settings)
            unready = worker_registry.model_unready(rows, settings.clip_model)
            model = rows[0].clip_model if rows else settings.clip_model
    except Exception:  # noqa: BLE001 - no banner rather than no page
        return None
    if not rows:
        return {"problem": "No worker is running: new jobs wait in the queue and none starts.",
                "fix": f"To fix: {START_A_WORKER}."}
    if unready is not None:
        return {"problem": f"No worker can load the CLIP model '{model}': new jobs are refused.",
                "fix": f"To fix: {worker_registry.model_help(model or settings.clip_model)}.",
                "detail": unready}
    return None


def _assets() -> HealthCheck:
    from server.core.threejs import node_modules_dir

    where = node_modules_dir()
    missing = missing_npm_files(where)
    if missing:
        return HealthCheck(ok=False, detail=f"missing under {where}: "
                                            f"{', '.join(missing)} (run `npm ci`, or install the wheel)")
    return HealthCheck(ok=True)


def _check(probe: Callable[[], None]) -> HealthCheck:
    try:
        probe()
    except Exception as exc:  # noqa: BLE001 - any failure is "not ok"; its type says which
        return HealthCheck(ok=False, detail=type(exc).__name__)
    return HealthCheck(ok=True)


async def _within_deadline(call: Callable, late):
    loop = asyncio.get_running_loop()
    try:
        return await asyncio.wait_for(loop.run_in_executor(_executor, call), DEADLINE_S)
    except asyncio.TimeoutError:
        return late


async def health(settings: Settings, details: bool) -> Health:
    """The service's health; ``details`` (a caller with the token): the live workers by name and
    the model's state in words, which the public answer leaves out."""
    late = HealthCheck(ok=False, detail=f"no answer within {DEADLINE_S:g} s")
    db, broker, storage, (model, workers) = await asyncio.gather(
        _within_deadline(lambda: _check(lambda: _database(settings)), late),
        _within_deadline(lambda: _check(lambda: worker_registry.check_broker(DEADLINE_S)), late),
        _within_deadline(lambda: _check(lambda: _storage(settings)), late),
        _within_deadline(lambda: _workers(settings), (late, [])),
    )
    # Only a model that no live worker can load degrades the service; no worker yet does not.
    model_blocks = model.detail is not None and not model.ok and bool(workers) and all(
        w.model_status == "failed" for w in workers)
    assets = _assets()
    ok = db.ok and broker.ok and storage.ok and assets.ok and not model_blocks
    if not details:
        model, workers, assets = HealthCheck(ok=model.ok), [], HealthCheck(ok=assets.ok)
    return Health(status="ok" if ok else "degraded", database=db, broker=broker, storage=storage,
                  model=model, workers=workers, assets=assets)
