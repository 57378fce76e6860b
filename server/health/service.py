"""The health checks: database, broker, storage."""
from __future__ import annotations

from typing import Callable

from sqlalchemy import text

from server.core import queue
from server.core.db import get_engine
from server.core.settings import Settings
from server.health.schemas import Health, HealthCheck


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


def health(settings: Settings) -> Health:
    db = _check(_database)
    broker = _check(queue.check_broker)
    storage = _check(lambda: _storage(settings))
    ok = db.ok and broker.ok and storage.ok
    return Health(status="ok" if ok else "degraded", database=db, broker=broker, storage=storage)
