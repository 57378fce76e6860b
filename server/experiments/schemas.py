"""Request and response shapes of the experiments domain.

The request's rules beyond its shape (known scenes, categories present, variant keys and values,
an empty matrix, the job cap) are ``lasst.experiments.ExperimentSpec``'s and ``plan``'s; here
are only what the API alone refuses (server-owned settings, style images, long prompts).
"""
from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator

from server.core.models import JobStatus
from server.core.text import (MAX_ID, MAX_NAME, check_prompts, check_strings_in, check_text,
                              preview)
from server.jobs.job_settings import SERVER_OWNED_SETTINGS, check_setting_types


def _no_server_settings(where: str, values: dict[str, Any]) -> None:
    owned = sorted(SERVER_OWNED_SETTINGS & set(values))
    if owned:
        raise ValueError(f"{where}: setting(s) chosen by the server, not by an experiment: "
                         f"{', '.join(owned)}")


class RunCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    scene_id: str = Field(max_length=36)
    prompts: dict[str, str] = Field(
        max_length=41,
        description='{category: prompt}, category by NYU40 name, alias or id, in styling order')

    @field_validator("scene_id")
    @classmethod
    def _scene_id(cls, v: str) -> str:
        return check_text(v, "scene_id", MAX_ID)

    @field_validator("prompts")
    @classmethod
    def _prompts(cls, v: dict[str, str]) -> dict[str, str]:
        """The same text rules as ``POST /jobs``'s prompts (the request is stored as sent: the
        check only refuses)."""
        check_prompts(v)
        return v


class ExperimentCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=MAX_NAME)
    # minItems declared for clients; the service says "no run" in its own sentence
    runs: list[RunCreate] = Field(max_length=1000, json_schema_extra={"minItems": 1},
                                  description="one scene with one prompt set each")
    variants: dict[str, dict[str, Any]] | None = Field(
        default=None, max_length=50,
        description="{name: {setting: value}}, the first being the base; each variant names only "
                    "what it changes. Default: the paper's matrix (base = sampling lasst, mask gt, "
                    "regularization hsv; then sampling=text2mesh, mask=none, mask=predicted (only "
                    "on scenes with predicted labels), regularization=rgb, regularization=none)")
    # Strict: "5" and true are not numbers.
    seeds: list[StrictInt] | None = Field(default=None, max_length=100,
                                          description="default [0]")
    iterations: int | None = Field(default=None, ge=1, strict=True,
                                   description="per category; default lasst's")
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="StylizeSettings fields shared by every job (e.g. image_size); device, "
                    "threads and precision are the server's")

    @field_validator("variants")
    @classmethod
    def _variants(cls, v: dict[str, dict[str, Any]] | None) -> dict[str, dict[str, Any]] | None:
        for name, changes in (v or {}).items():
            check_text(name, "a variant name", MAX_NAME)
            check_strings_in(changes, f"variant {preview(name, 20)}")
            _no_server_settings(f"variant '{name}'", changes)
            check_setting_types(changes, f"variant {preview(name, 20)}")
        return v

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return check_text(v, "the experiment name", MAX_NAME)

    @field_validator("options")
    @classmethod
    def _options(cls, v: dict[str, Any]) -> dict[str, Any]:
        check_strings_in(v, "options")
        _no_server_settings("options", v)
        check_setting_types(v)
        return v

    def spec_body(self) -> dict[str, Any]:
        """The body in ``ExperimentSpec.from_dict``'s shape (fields left out keep its defaults)."""
        return self.model_dump(mode="json", exclude_none=True)


class VariantProgress(BaseModel):
    variant: str
    jobs: int
    counts: dict[str, int] = Field(description="jobs per status")
    iterations_done: int
    iterations_total: int
    progress: float = Field(description="iterations done / total, in 0..1")


class Failure(BaseModel):
    job_id: str
    run: int
    variant: str
    seed: int
    reason: str = Field(description="the job's error, first line")


class Skipped(BaseModel):
    run: int
    variant: str
    scene: str
    reason: str


class CellPublic(BaseModel):
    run: int
    variant: str
    seed: int
    scene_id: str
    job_id: str
    status: JobStatus
    reused: bool = Field(description="an earlier succeeded job with equal scene, prompts, "
                                     "settings and CLIP model")


class ExperimentPublic(BaseModel):
    id: str
    name: str
    status: str = Field(description="queued | running | succeeded | failed | cancelled: running "
                                    "while a job is queued or running and any has started; once "
                                    "all are final, succeeded if all succeeded, else cancelled if "
                                    "any was cancelled, else failed")
    created_at: dt.datetime
    clip_model: str
    cancel_requested: bool
    jobs: int
    reused: int = Field(description="cells answered by an existing succeeded job")
    counts: dict[str, int] = Field(description="jobs per status")
    variants: list[VariantProgress]
    remaining_iterations: int
    seconds_per_iteration: float | None = Field(
        description="measured on this experiment's jobs (wall time from start, per iteration)")
    eta_seconds: float | None = Field(
        description="seconds until the last of its queued or running jobs ends, from the "
                    "service's one run-time estimator (the queue ahead included, as the jobs' "
                    "own estimates give it); 0 when none is queued or running")
    eta_basis: str | None = Field(
        default=None, description="what eta_seconds rests on, in one sentence")
    failures: list[Failure]
    skipped: list[Skipped]
    study_id: str | None
    spec: dict[str, Any] = Field(description="the request, with every default filled in")
    cells: list[CellPublic]
    links: dict[str, str]


class ExperimentList(BaseModel):
    items: list[ExperimentPublic]
    total: int
    limit: int
    offset: int
