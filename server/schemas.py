"""Pydantic v2 models of every request and response.

Three shapes per resource:

* ``*Create``: what a client sends (validated, nothing server-chosen in it);
* ``*Stored``: a full row as the service sees it (paths, bookkeeping), read from the ORM;
* ``*Public``: what the API answers (no file paths, no internal fields).
"""
from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Dataset = Literal["scannet", "scenenn", "other"]
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]
Sampling = Literal["lasst", "text2mesh"]
Mask = Literal["gt", "predicted", "none"]
Regularization = Literal["hsv", "rgb", "none"]

#: StylizeSettings fields a client may not set: the server decides where and how jobs run.
SERVER_OWNED_SETTINGS = frozenset({"device", "threads", "precision", "mlp_precision"})


class ErrorResponse(BaseModel):
    detail: str = Field(description="One human-readable sentence saying what is wrong.")


# --- scenes ---------------------------------------------------------------------------------------
class CategoryCount(BaseModel):
    id: int = Field(description="NYU40 id")
    name: str = Field(description="NYU40 name")
    vertices: int = Field(description="vertices carrying this label")


class SceneCreate(BaseModel):
    """The non-file fields of ``POST /scenes`` (files arrive as multipart parts)."""

    dataset: Dataset = "other"
    name: str = Field(default="", max_length=255)

    @field_validator("name")
    @classmethod
    def _strip(cls, v: str) -> str:
        return v.strip()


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
    created_at: dt.datetime


class ScenePublic(BaseModel):
    id: str
    dataset: Dataset
    name: str
    num_vertices: int
    num_faces: int
    has_colors: bool
    has_labels: bool
    has_predicted_labels: bool
    categories: list[CategoryCount] = Field(description="categories present (ground truth)")
    predicted_categories: list[CategoryCount] | None = Field(
        default=None, description="categories present in the predicted labels, if uploaded"
    )
    warnings: list[str]
    created_at: dt.datetime

    @classmethod
    def from_stored(cls, s: SceneStored) -> "ScenePublic":
        return cls(
            id=s.id,
            dataset=s.dataset,
            name=s.name,
            num_vertices=s.num_vertices,
            num_faces=s.num_faces,
            has_colors=s.has_colors,
            has_labels=len(s.categories) > 0,
            has_predicted_labels=s.predicted_labels_path is not None,
            categories=s.categories,
            predicted_categories=s.predicted_categories,
            warnings=s.warnings,
            created_at=s.created_at,
        )


class SceneList(BaseModel):
    items: list[ScenePublic]
    total: int
    limit: int
    offset: int


# --- jobs -----------------------------------------------------------------------------------------
class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    scene_id: str = Field(max_length=36)
    prompts: dict[str, str] = Field(
        description='{category: prompt}, category by NYU40 name, alias or id, e.g. {"floor": "wooden floor"}',
        min_length=1,
        max_length=41,
    )
    forbidden: list[str] | None = Field(
        default=None, description="negative prompts; default: the method's four", max_length=32
    )
    sampling: Sampling = "lasst"
    mask: Mask = "gt"
    regularization: Regularization = "hsv"
    iterations: int | None = Field(default=None, ge=1, description="per category; default 700")
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1)
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="further StylizeSettings fields (e.g. image_size, lr); device, threads and "
        "precision are the server's",
    )

    @field_validator("prompts")
    @classmethod
    def _prompts(cls, v: dict[str, str]) -> dict[str, str]:
        out: dict[str, str] = {}
        for key, prompt in v.items():
            key_s = key.strip()
            text = prompt.strip()
            if not key_s:
                raise ValueError("a prompt's category is empty")
            if not text:
                raise ValueError(f"the prompt for {key_s!r} is empty")
            if len(text) > 1000:
                raise ValueError(f"the prompt for {key_s!r} is longer than 1000 characters")
            if text.lower().startswith("image:"):
                raise ValueError("style-image prompts are not accepted over the API; use text")
            out[key_s] = text
        return out

    @field_validator("forbidden")
    @classmethod
    def _forbidden(cls, v: list[str] | None) -> list[str] | None:
        if v is None:
            return None
        out = [s.strip() for s in v]
        if any(not s for s in out):
            raise ValueError("forbidden prompts must not be empty")
        if any(len(s) > 1000 for s in out):
            raise ValueError("a forbidden prompt is longer than 1000 characters")
        return out

    @field_validator("options")
    @classmethod
    def _options(cls, v: dict[str, Any]) -> dict[str, Any]:
        owned = sorted(SERVER_OWNED_SETTINGS & set(v))
        if owned:
            raise ValueError(f"setting(s) chosen by the server, not by a job: {', '.join(owned)}")
        clash = sorted({"sampling", "mask", "regularization", "iterations", "seed", "forbidden"} & set(v))
        if clash:
            raise ValueError(f"give {', '.join(clash)} as top-level field(s), not in options")
        return v


class JobProgress(BaseModel):
    category_index: int | None = Field(default=None, description="1-based index of the category being styled")
    category_count: int | None = None
    category_name: str | None = None
    iteration: int | None = None
    iterations: int | None = None
    loss: float | None = None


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


RESULT_FILES = {
    "result.obj": "scene.obj",
    "before.png": "before.png",
    "after.png": "after.png",
    "report.json": "report.json",
}


class JobPublic(BaseModel):
    id: str
    scene_id: str
    status: JobStatus
    prompts: dict[str, str]
    forbidden: list[str]
    settings: dict[str, Any] = Field(description="every StylizeSettings value the job runs with")
    clip_model: str
    progress: JobProgress
    timings: dict[str, Any] | None = Field(
        default=None, description="seconds: queued, total, and per category preprocessing/optimisation"
    )
    clip_score: float | None = Field(default=None, description="mean CLIP score over the categories")
    error: str | None
    cancel_requested: bool
    attempts: int
    created_at: dt.datetime
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    results: dict[str, str] | None = Field(
        default=None, description="download URLs, once the job succeeded"
    )

    @classmethod
    def from_stored(cls, j: JobStored) -> "JobPublic":
        results = None
        if j.status == "succeeded":
            results = {name: f"/jobs/{j.id}/{name}" for name in RESULT_FILES}
        return cls(
            id=j.id,
            scene_id=j.scene_id,
            status=j.status,
            prompts=j.prompts,
            forbidden=j.forbidden,
            settings=j.settings,
            clip_model=j.clip_model,
            progress=JobProgress(
                category_index=j.category_index,
                category_count=j.category_count,
                category_name=j.category_name,
                iteration=j.iteration,
                iterations=j.iterations,
                loss=j.loss,
            ),
            timings=j.timings,
            clip_score=j.clip_score,
            error=j.error,
            cancel_requested=j.cancel_requested,
            attempts=j.attempts,
            created_at=j.created_at,
            started_at=j.started_at,
            finished_at=j.finished_at,
            results=results,
        )


class JobList(BaseModel):
    items: list[JobPublic]
    total: int
    limit: int
    offset: int


class HealthCheck(BaseModel):
    ok: bool
    detail: str | None = None


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: HealthCheck
    broker: HealthCheck
    storage: HealthCheck
