"""The health checks: database, broker, storage."""
from __future__ import annotations

from typing import Callable

from sqlalchemy import text

from server.core import lifecycle, queue
from server.core.db import get_engine, session_scope
from server.core.settings import Settings
from server.health.schemas import Health, HealthCheck, WorkerModel


def _check(probe: Callable[[], None]) -> HealthCheck:
    try:
        probe()
    except Exception as exc:  # noqa: BLE001 - any failure is "not ok"; its type says which
        return HealthCheck(ok=False, detail=type(exc).__name__)
    return HealthCheck(ok=True)


def _database() -> None:
    with get_engine().connect() as conn:
        conn.execute(text("SELECT 1"))


def _storage(settings: Settings) -> None:
    storage = settings.storage
    storage.ensure_dirs()
    storage.health_check()


def _workers(settings: Settings) -> tuple[HealthCheck, list[WorkerModel]]:
    """The live workers and whether the model is ready (``lifecycle.model_unready``'s rule)."""
    try:
        with session_scope() as session:
            rows = lifecycle.live_workers(session, settings)
            workers = [WorkerModel.model_validate(w, from_attributes=True) for w in rows]
            unready = lifecycle.model_unready(rows, settings.clip_model)
    except Exception as exc:  # noqa: BLE001 - the database check reports the cause
        return HealthCheck(ok=False, detail=type(exc).__name__), []
    if unready is not None:
        return HealthCheck(ok=False, detail=unready), workers
    if not any(w.model_status == "loaded" for w in workers):
        state = "is still loading it" if workers else "has reported yet"
        return HealthCheck(ok=False, detail=f"no worker {state}; jobs wait in the queue"), workers
    return HealthCheck(ok=True, detail=", ".join(sorted({w.clip_model for w in workers
                                                         if w.model_status == "loaded"}))), workers


def health(settings: Settings) -> Health:
    db = _check(_database)
    broker = _check(queue.check_broker)
    storage = _check(lambda: _storage(settings))
    model, workers = _workers(settings)
    # Only a model that no live worker can load degrades the service; no worker yet does not.
    model_blocks = model.detail is not None and not model.ok and bool(workers) and all(
        w.model_status == "failed" for w in workers)
    ok = db.ok and broker.ok and storage.ok and not model_blocks
    return Health(status="ok" if ok else "degraded", database=db, broker=broker, storage=storage,
                  model=model, workers=workers)
