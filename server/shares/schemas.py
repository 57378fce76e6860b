"""The shapes of ``/shares`` (make, list, revoke a link) and of what a link opens."""
from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from server.core.text import check_id

#: A link lives a week unless its maker chooses; never more than 90 days, never under a minute.
DEFAULT_LIFETIME_S = 7 * 86400
MAX_LIFETIME_S = 90 * 86400
MIN_LIFETIME_S = 60

ShareKind = Literal["job", "experiment"]
ShareState = Literal["active", "revoked", "expired"]


class ShareCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: ShareKind = Field(description="what the link shows: a job or an experiment")
    target_id: str = Field(max_length=64, description="the job's or the experiment's id")
    lifetime_s: int = Field(
        default=DEFAULT_LIFETIME_S, ge=MIN_LIFETIME_S, le=MAX_LIFETIME_S,
        description=f"seconds the link opens its page, from now ({MIN_LIFETIME_S} s to "
                    f"{MAX_LIFETIME_S // 86400} days; a week unless given)")

    @field_validator("target_id")
    @classmethod
    def _target(cls, v: str) -> str:
        return check_id(v, "target_id")


class SharePublic(BaseModel):
    id: str
    kind: ShareKind
    target_id: str
    created_at: dt.datetime
    expires_at: dt.datetime
    revoked_at: dt.datetime | None
    state: ShareState = Field(description="active until it is revoked or expires")


class ShareCreated(SharePublic):
    token: str = Field(description="the link's secret; shown this once (only its hash is kept)")
    url: str = Field(description="the read-only page the link opens, a path on this server")


class ShareList(BaseModel):
    items: list[SharePublic]


class SharedView(BaseModel):
    """What a link opens, as JSON: the job or experiment, its jobs and their scenes (every id
    the link's other routes answer for)."""

    kind: ShareKind
    target_id: str
    expires_at: dt.datetime
    job_ids: list[str]
    scene_ids: list[str]
