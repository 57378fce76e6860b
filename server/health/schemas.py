"""Shape of ``GET /healthz``."""
from __future__ import annotations

from typing import Literal

import datetime as dt

from pydantic import BaseModel, Field


class HealthCheck(BaseModel):
    ok: bool
    detail: str | None = None


class WorkerModel(BaseModel):
    name: str = Field(description="<host>:<pid> of the worker process")
    clip_model: str
    model_status: Literal["loading", "loaded", "failed"]
    model_error: str | None = Field(default=None, description="why the model could not be loaded")
    heartbeat_at: dt.datetime


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: HealthCheck
    broker: HealthCheck
    storage: HealthCheck
    model: HealthCheck | None = Field(
        default=None, description="whether a live worker loaded the CLIP model; not ok (and the "
        "status degraded) when every live worker failed to load it")
    workers: list[WorkerModel] = Field(default_factory=list, description="live workers")
    assets: HealthCheck | None = Field(
        default=None, description="whether the web pages' files are installed (three.js, Swagger "
        "UI, Redoc); not ok, naming the missing files, when the viewers or /docs cannot work")
