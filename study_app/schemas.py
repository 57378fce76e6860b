"""Pydantic models of the study admin API (participant pages are HTML)."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

#: What ``_http_url`` takes, declared for the OpenAPI document (the validator enforces it, in a
#: sentence a person reads).
HTTP_URL_PATTERN = r"^[hH][tT][tT][pP][sS]?://"

SettingValue = str | int | float | bool | list[Any]


class ComparisonCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=255,
                      description="Shown to admins only, e.g. 'Sampling (LASST vs Text2Mesh)'")
    setting_a: dict[str, SettingValue] = Field(
        description="The compared key(s) and A's values, e.g. {\"sampling\": \"lasst\"}")
    setting_b: dict[str, SettingValue] = Field(
        description="The same key(s) with B's values, e.g. {\"sampling\": \"text2mesh\"}")

    @field_validator("name")
    @classmethod
    def _strip(cls, v: str) -> str:
        v = v.strip()
        if not v:
            raise ValueError("name must not be blank")
        return v


class ExclusionRule(BaseModel):
    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(default=True, description="Apply the rule before the results table")
    max_catch_failure_rate: float = Field(
        default=0.25, ge=0.0, le=1.0,
        description="Participants failing a larger share of their catch trials are excluded")


class StudyCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=255, description="Admin-facing name")
    title: str = Field(default="Room style study", min_length=1, max_length=255,
                       description="Page title participants see; must not reveal the settings")
    consent_text: str | None = Field(default=None, max_length=20000,
                                     description="Consent page text (a default is provided)")
    group_size: int = Field(default=30, ge=1, le=500)
    groups_per_participant: int = Field(default=10, ge=1, le=100)
    catch_trials: int = Field(default=0, ge=0, le=50,
                              description="Catch trials added to each group (original vs result)")
    exclusion: ExclusionRule = Field(default_factory=ExclusionRule)
    completion_code: str | None = Field(
        default=None, min_length=1, max_length=64,
        description="One completion code for everyone (as crowdsourcing sites give); "
                    "default: a random code per participant")
    lease_minutes: int = Field(
        default=60, ge=1, le=7 * 24 * 60,
        description="A group not finished this many minutes after it was handed out returns its "
                    "unanswered pairs to the pool")
    platform: Literal["none", "prolific", "mturk"] = Field(
        default="none",
        description="Crowd platform whose link parameters name the participant, study and "
                    "session: prolific (PROLIFIC_PID, STUDY_ID, SESSION_ID), mturk (workerId, "
                    "hitId, assignmentId), none (pid)")
    completion_url: str | None = Field(
        default=None, min_length=1, max_length=2000, json_schema_extra={"pattern": HTTP_URL_PATTERN},
        description="Where a finished participant is sent; {code} is replaced by the completion code")
    return_url: str | None = Field(
        default=None, min_length=1, max_length=2000, json_schema_extra={"pattern": HTTP_URL_PATTERN},
        description="Where a participant who does not consent is sent (the platform's return URL)")
    researcher_contact: str | None = Field(
        default=None, min_length=1, max_length=500,
        description="Who participants can write to (an e-mail address, a name and address); "
                    "shown on the consent page")
    allow_empty: bool = Field(default=False,
                              description="Create the study even if no pair is found yet")
    status: Literal["open", "paused"] = Field(
        default="open", description="paused: created closed to participants, to check its "
                                    "design warnings and preview it before opening it")
    comparisons: list[ComparisonCreate] = Field(min_length=1, max_length=50)


    @field_validator("completion_url", "return_url")
    @classmethod
    def _http_url(cls, v: str | None) -> str | None:
        if v is not None and not v.lower().startswith(("https://", "http://")):
            raise ValueError(f"must be an http(s) URL, got {v[:40]!r}")
        return v


class StudyUpdate(BaseModel):
    """``PATCH /studies/{id}``: the status; the name and the exclusion rule at any time; and the
    design settings (everything participants meet) until the first participant starts trials.
    Send only what changes; ``null`` removes an optional link, code or contact (and restores
    the default consent text)."""

    model_config = ConfigDict(extra="forbid")

    status: Literal["open", "paused", "closed"] | None = Field(
        default=None,
        description="open: running; paused: nothing new is handed out until reopened; "
                    "closed: finished, nothing more is recorded")
    name: str | None = Field(default=None, min_length=1, max_length=255,
                             description="Admin-facing name (at any time)")
    exclusion: ExclusionRule | None = Field(
        default=None, description="The catch-trial exclusion rule (at any time: it decides "
                                  "what the tables count, not what participants see)")
    group_size: int | None = Field(
        default=None, ge=1, le=500,
        description="Regular trials per group (only before the first participant starts)")
    groups_per_participant: int | None = Field(default=None, ge=1, le=100)
    catch_trials: int | None = Field(
        default=None, ge=0, le=50,
        description="Catch trials added to each group (only before the first participant "
                    "starts)")
    title: str | None = Field(default=None, min_length=1, max_length=255)
    consent_text: str | None = Field(default=None, max_length=20000)
    researcher_contact: str | None = Field(default=None, min_length=1, max_length=500)
    lease_minutes: int | None = Field(default=None, ge=1, le=7 * 24 * 60)
    platform: Literal["none", "prolific", "mturk"] | None = None
    completion_code: str | None = Field(default=None, min_length=1, max_length=64)
    completion_url: str | None = Field(
        default=None, min_length=1, max_length=2000, json_schema_extra={"pattern": HTTP_URL_PATTERN},
        description="Where a finished participant is sent; {code} is replaced by the "
                    "completion code; null removes it (only before the first participant "
                    "starts)")
    return_url: str | None = Field(default=None, min_length=1, max_length=2000,
                                   json_schema_extra={"pattern": HTTP_URL_PATTERN})

    @field_validator("completion_url", "return_url")
    @classmethod
    def _http_url(cls, v: str | None) -> str | None:
        if v is not None and not v.lower().startswith(("https://", "http://")):
            raise ValueError(f"must be an http(s) URL, got {v[:40]!r}")
        return v

    def design_changes(self) -> dict[str, Any]:
        """The design settings this request sets (an optional one None: remove it)."""
        return {k: getattr(self, k) for k in DESIGN_FIELDS if k in self.model_fields_set
                and (getattr(self, k) is not None or k in NULLABLE_FIELDS)}

    def anytime_changes(self) -> dict[str, Any]:
        """The settings that may change at any time (name, exclusion rule)."""
        out: dict[str, Any] = {}
        if self.name is not None:
            out["name"] = self.name
        if self.exclusion is not None:
            out["exclusion_enabled"] = self.exclusion.enabled
            out["max_catch_failure_rate"] = self.exclusion.max_catch_failure_rate
        return out


#: The settings ``PATCH /studies/{id}`` may change before the first participant starts.
DESIGN_FIELDS = ("group_size", "groups_per_participant", "catch_trials", "title",
                 "consent_text", "researcher_contact", "lease_minutes", "platform",
                 "completion_code", "completion_url", "return_url")
NULLABLE_FIELDS = ("consent_text", "researcher_contact", "completion_code", "completion_url",
                   "return_url")


class ParticipantExclusion(BaseModel):
    """``PUT /studies/{id}/participants/{code}/exclusion``: the admin's decision."""

    model_config = ConfigDict(extra="forbid")

    excluded: bool | None = Field(
        description="true: left out of every table and export; false: kept whatever the "
                    "catch-trial rule says; null: the rule decides again")


class ChoiceIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    trial: str = Field(min_length=1, max_length=64)
    side: Literal["left", "right"]
    response_ms: int | None = Field(default=None, ge=0, le=7 * 24 * 3600 * 1000)


class PracticeChoiceIn(BaseModel):
    """The practice trial's answer: which side was chosen (nothing else is sent or kept)."""

    model_config = ConfigDict(extra="forbid")

    side: Literal["left", "right"]


class ExperimentStudyCreate(BaseModel):
    """``POST /experiments/{id}/study``: the study's settings; its comparisons and pairs come
    from the experiment (its variants against its base, paired by run and seed)."""

    model_config = ConfigDict(extra="forbid")

    name: str | None = Field(default=None, min_length=1, max_length=255,
                             description="Admin-facing name; default: the experiment's")
    title: str = Field(default="Room style study", min_length=1, max_length=255,
                       description="Page title participants see; must not reveal the settings")
    consent_text: str | None = Field(default=None, max_length=20000)
    group_size: int = Field(default=30, ge=1, le=500)
    groups_per_participant: int = Field(default=10, ge=1, le=100)
    catch_trials: int = Field(default=0, ge=0, le=50)
    exclusion: ExclusionRule = Field(default_factory=ExclusionRule)
    completion_code: str | None = Field(default=None, min_length=1, max_length=64)
