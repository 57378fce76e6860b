"""Pydantic views shared by the rooms: a stored row as the service sees it, the error body.

Each room has three shapes per resource: ``*Create`` (what a client sends, in the room's
``schemas``), ``*Stored`` (a full row with paths and bookkeeping, here, read from the ORM) and
``*Public`` (what the API answers, in the room's ``schemas``).
"""
from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from server.core.models import Dataset, JobStatus


def shared_fields(source: BaseModel, target: type[BaseModel]) -> dict[str, Any]:
    """The values of ``source``'s fields that ``target`` has too (a stored row -> its public view)."""
    return {name: getattr(source, name) for name in target.model_fields if name in type(source).model_fields}


class ErrorResponse(BaseModel):
    detail: str = Field(description="One human-readable sentence saying what is wrong.")


class CategoryCount(BaseModel):
    id: int = Field(description="NYU40 id")
    name: str = Field(description="NYU40 name")
    vertices: int = Field(description="vertices carrying this label")


class SceneStored(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    dataset: Dataset
    name: str
    mesh_path: str
    labels_path: str | None
    predicted_labels_path: str | None
    num_vertices: int
    num_faces: int
    has_colors: bool
    categories: list[CategoryCount]
    predicted_categories: list[CategoryCount] | None
    warnings: list[str]
    labels_provenance: dict[str, Any] | None = None
    content_hash: str | None = None
    created_at: dt.datetime


class JobStored(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    scene_id: str
    prompts: dict[str, str]
    forbidden: list[str]
    settings: dict[str, Any]
    clip_model: str
    status: JobStatus
    category_index: int | None
    category_count: int | None
    category_name: str | None
    iteration: int | None
    iterations: int | None
    loss: float | None
    phase: str | None = None
    timings: dict[str, Any] | None
    clip_score: float | None
    error: str | None
    result_dir: str | None
    idempotency_key: str | None
    request_hash: str | None
    cancel_requested: bool
    attempts: int
    worker: str | None
    created_at: dt.datetime
    enqueued_at: dt.datetime | None
    started_at: dt.datetime | None
    heartbeat_at: dt.datetime | None
    finished_at: dt.datetime | None
