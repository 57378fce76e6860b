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
    """Every error the service answers, whatever raised it (a route, a request guard, the
    validation of a request, an outage)."""

    detail: str = Field(description="One human-readable sentence saying what is wrong.")


#: What each error status of the service means, for the OpenAPI document.
ERROR_MEANINGS = {
    400: "the request is malformed",
    401: "no bearer token, or a wrong one",
    403: "a session without its CSRF value, or a page that refuses this caller",
    404: "no such resource",
    405: "the path exists, but not for this method (the Allow header lists its methods)",
    409: "the resource's state forbids it (e.g. a job held by an experiment, a study underway)",
    410: "the resource is gone (e.g. a closed study)",
    413: "the body is over the server's limit",
    415: "the body's media type is not one this route reads",
    422: "the request is well-formed but invalid: the sentence says which field and why",
    429: "too many failed attempts from this client: retry after the Retry-After seconds",
    503: "the database, the broker or the storage is unavailable: retry after Retry-After",
    507: "the server's disk is full: nothing was stored",
}


#: Where the OpenAPI document keeps the error body (``server.core.apidocs.finish_document``
#: puts it there): errors are JSON even where the route itself answers CSV, PNG or a page.
ERROR_SCHEMA_REF = "#/components/schemas/ErrorResponse"


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` of a route or router: each status with the one error body."""
    return {code: {"description": ERROR_MEANINGS[code],
                   "content": {"application/json": {"schema": {"$ref": ERROR_SCHEMA_REF}}}}
            for code in codes}


#: The errors any route of the JSON API may answer.
API_ERRORS = error_responses(400, 401, 403, 404, 409, 413, 415, 422, 429, 503, 507)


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
