"""Shape of ``GET /healthz``."""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel


class HealthCheck(BaseModel):
    ok: bool
    detail: str | None = None


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: HealthCheck
    broker: HealthCheck
    storage: HealthCheck
