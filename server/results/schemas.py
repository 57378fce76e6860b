"""Request and response shapes of the results room."""
from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class ResultStored(BaseModel):
    """A ``method_results`` row as the service reads it."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    scene_id: str
    method: str
    prompts: dict[str, str]
    notes: str
    mesh_path: str
    files: list[str]
    canonical_path: str
    colour_kind: Literal["vertex", "texture"]
    num_vertices: int
    num_faces: int
    distance: float
    tolerance: float
    warnings: list[str]
    content_hash: str
    created_at: dt.datetime


class ResultPublic(BaseModel):
    id: str
    scene_id: str
    method: str = Field(description="the method that made the result (its name as uploaded)")
    prompts: dict[str, str] = Field(description="NYU40 category name -> the prompt it was "
                                                "styled with")
    notes: str
    files: list[str] = Field(description="the files stored: the mesh, then those it names")
    colour_kind: Literal["vertex", "texture"] = Field(
        description="how the result carries its colour: vertex colours, or a base-colour "
                    "texture over UVs")
    num_vertices: int
    num_faces: int
    distance: float = Field(description="95th percentile distance between the result's surface "
                                        "and the scene's (both ways, the larger), scene units")
    tolerance: float = Field(description="the largest distance accepted for this scene")
    warnings: list[str]
    created_at: dt.datetime

    @classmethod
    def from_stored(cls, r: ResultStored) -> "ResultPublic":
        return cls(**{k: getattr(r, k) for k in cls.model_fields})


class ResultList(BaseModel):
    items: list[ResultPublic]
    total: int
    limit: int
    offset: int


class MethodContext(BaseModel):
    prompts: dict[str, str]
    results: int
    ids: list[str] = Field(description="the results' ids (uploaded) or the jobs' ids (lasst)")


class MethodEntry(BaseModel):
    method: str
    kind: Literal["lasst", "uploaded"]
    results: int
    contexts: list[MethodContext]


class SceneMethods(BaseModel):
    scene_id: str
    methods: list[MethodEntry]
