"""Request shapes of a study over methods (``POST /studies/methods``)."""
from __future__ import annotations

from pydantic import Field

from study_app.schemas import StudyCreate


class MethodStudyCreate(StudyCreate):
    """A study whose conditions are methods: uploaded ones (``POST /scenes/{id}/results``) and
    lasst's own (``lasst``, or an experiment variant's name); every setting of a study but its
    comparisons, which the methods make."""

    comparisons: list = Field(default_factory=list, max_length=0,
                              description="made from the methods: leave out")
    methods: list[str] = Field(min_length=2, max_length=12,
                               description="the methods compared, such as "
                                           "['lasst', 'text2mesh', 'scenetex']")
    reference: str | None = Field(default=None, max_length=64,
                                  description="pair each method with this one only (None: every "
                                              "two methods)")
    scene_ids: list[str] | None = Field(default=None, max_length=500,
                                        description="the scenes to draw pairs from (None: all)")
