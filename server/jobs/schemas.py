"""Request and response shapes of the jobs domain."""
from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from server.core.models import JobStatus
from server.core.schemas import JobStored, shared_fields
from server.core.storage import RESULT_FILES
from server.core.text import (MAX_ID, MAX_PROMPT, check_prompts, check_strings_in, check_text,
                              preview)
from server.jobs.job_settings import (DEFAULTS, SERVER_OWNED_SETTINGS, Mask, Regularization,
                                      Sampling, check_setting_types)

#: Settings a request gives as top-level fields, not in ``options``.
TOP_LEVEL_SETTINGS = ("sampling", "mask", "regularization", "iterations", "seed", "forbidden")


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
    sampling: Sampling = DEFAULTS["sampling"]
    mask: Mask = DEFAULTS["mask"]
    regularization: Regularization = DEFAULTS["regularization"]
    # Strict: "5" and true are not numbers (pydantic would take both for 5 and 1).
    iterations: int | None = Field(default=None, ge=1, strict=True,
                                   description=f"per category; default {DEFAULTS['iterations']}")
    seed: int | None = Field(default=None, ge=0, le=2**31 - 1, strict=True)
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="further StylizeSettings fields (e.g. image_size, lr); device, threads and "
        "precision are the server's",
    )

    @field_validator("scene_id")
    @classmethod
    def _scene_id(cls, v: str) -> str:
        return check_text(v, "scene_id", MAX_ID)

    @field_validator("prompts")
    @classmethod
    def _prompts(cls, v: dict[str, str]) -> dict[str, str]:
        return check_prompts(v)

    @field_validator("forbidden")
    @classmethod
    def _forbidden(cls, v: list[str] | None) -> list[str] | None:
        if v is None:
            return None
        out = [check_text(s, "a forbidden prompt", 10 * MAX_PROMPT).strip() for s in v]
        if any(not s for s in out):
            raise ValueError("forbidden prompts must not be empty")
        if any(len(s) > MAX_PROMPT for s in out):
            raise ValueError(f"a forbidden prompt is longer than {MAX_PROMPT} characters")
        return out

    @field_validator("options")
    @classmethod
    def _options(cls, v: dict[str, Any]) -> dict[str, Any]:
        check_strings_in(v, "options")
        unknown = sorted(set(v) - set(DEFAULTS))
        if unknown:
            shown = ", ".join(preview(k, 24) for k in unknown[:3])
            more = f" and {len(unknown) - 3} more" if len(unknown) > 3 else ""
            raise ValueError(f"unknown setting(s): {shown}{more}")
        owned = sorted(SERVER_OWNED_SETTINGS & set(v))
        if owned:
            raise ValueError(f"setting(s) chosen by the server, not by a job: {', '.join(owned)}")
        clash = sorted(set(TOP_LEVEL_SETTINGS) & set(v))
        if clash:
            raise ValueError(f"give {', '.join(clash)} as top-level field(s), not in options")
        check_setting_types(v)
        return v


class JobProgress(BaseModel):
    category_index: int | None = Field(default=None, description="1-based index of the category being styled")
    category_count: int | None = None
    category_name: str | None = None
    iteration: int | None = None
    iterations: int | None = None
    loss: float | None = None


class JobQueue(BaseModel):
    position: int = Field(description="1 for the next job to start")
    ahead: int = Field(description="jobs running or queued before this one")
    expected_start_at: dt.datetime
    estimated_seconds: float = Field(description="the job's expected run time once started")
    basis: str = Field(description="what the expected start and run time are computed from")


class JobPublic(BaseModel):
    id: str
    scene_id: str
    status: JobStatus
    phase: str | None = Field(
        default=None, description='what the run is doing: "loading", "searching views", '
        '"optimising", "exporting" or "baking"; "done" once it succeeded (null before a worker '
        'starts it; a failed or cancelled job keeps the phase it stopped in)')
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
    queue: JobQueue | None = Field(
        default=None, description="a queued job's place in the queue and expected start")

    @classmethod
    def from_stored(cls, j: JobStored, queue: "JobQueue | None" = None) -> "JobPublic":
        results = None
        if j.status == "succeeded":
            results = {name: f"/jobs/{j.id}/{name}" for name in RESULT_FILES}
        return cls(**shared_fields(j, cls), progress=JobProgress(**shared_fields(j, JobProgress)),
                   results=results, queue=queue if j.status == "queued" else None)


class CategoryLosses(BaseModel):
    name: str = Field(description="the category (NYU40 name), or room with mask=none")
    iterations: list[int] = Field(description="1-based iterations the values below belong to")
    semantic: list[float | None]
    forbidden: list[float | None]
    regularization: list[float | None]
    total: list[float | None]


class JobLosses(BaseModel):
    """A job's loss curve per category, in the order they run; evenly thinned to at most 500
    points per category (the latest iteration is always the last point)."""

    categories: list[CategoryLosses]


class JobList(BaseModel):
    items: list[JobPublic]
    total: int
    limit: int
    offset: int
