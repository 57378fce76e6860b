"""Request and response shapes of the scenes room."""
from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, Field, field_validator

from server.core.models import Dataset
from server.core.schemas import CategoryCount, SceneStored, shared_fields


class SceneCreate(BaseModel):
    """The non-file fields of ``POST /scenes`` (files arrive as multipart parts)."""

    dataset: Dataset = "other"
    name: str = Field(default="", max_length=255)

    @field_validator("name")
    @classmethod
    def _strip(cls, v: str) -> str:
        return v.strip()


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
    labels_provenance: dict[str, Any] | None = Field(
        default=None,
        description="set when the labels were predicted on upload (`labels=auto`): how, as the "
                    "sidecar of `lasst label` records it (format `lasst-predicted-labels/1`: the "
                    "structure method, up axis, floor and ceiling heights, walls found, vertices "
                    "per label); null for uploaded labels")
    content_hash: str | None = Field(
        default=None, description="sha256 of the upload (its files and what they mean): the "
                                  "same upload again is this scene; `lasst study import` "
                                  "matches a results folder's scene names by it too")
    created_at: dt.datetime

    @classmethod
    def from_stored(cls, s: SceneStored) -> "ScenePublic":
        return cls(**shared_fields(s, cls), has_labels=len(s.categories) > 0,
                   has_predicted_labels=s.predicted_labels_path is not None)


class SceneList(BaseModel):
    items: list[ScenePublic]
    total: int
    limit: int
    offset: int


class PredictedStructure(BaseModel):
    """The labels ``labels=auto`` predicted for a scene, one entry per vertex, for a 3D view."""

    labels: list[int] = Field(description="NYU40 id per vertex: 2 floor, 1 wall, 22 ceiling, "
                                          "0 unlabelled")
    confidence: list[float] | None = Field(
        description="per vertex, in [0, 1]: how sure its label is (for an unlabelled vertex, "
                    "how sure it is none of floor, wall, ceiling)")
    provenance: dict[str, Any] = Field(description="how the labels were predicted (the scene's "
                                                   "labels_provenance)")
