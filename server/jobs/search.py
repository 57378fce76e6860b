"""Finding jobs by what they ran with, and how the settings of several jobs differ: the runs view's
logic (``/app/runs``).

A job keeps every setting it ran with (``jobs.settings``, the full ``StylizeSettings`` dict), so
a filter is ``name=value`` on any of them (``regularization=rgb``, ``iterations=200``,
``forbidden=["a wall"]``); the value is read as JSON where it parses and as text otherwise, and
matches a job whose value is equal either way (``seed=1`` and ``seed="1"`` alike).
"""
from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.errors import Invalid
from server.core.models import JOB_STATUSES, Job
from server.core.schemas import JobStored
from server.jobs.job_settings import DEFAULTS

#: The newest jobs a search reads (filtered by scene and status in the database, by settings and
#: prompt text here).
SEARCH_WINDOW = 2000


def parse_filters(lines: Iterable[str]) -> dict[str, Any]:
    """``{setting: value}`` from ``name=value`` lines (blank ones skipped); Invalid for a line
    without ``=`` or an unknown setting."""
    out: dict[str, Any] = {}
    for line in lines:
        line = line.strip()
        if not line:
            continue
        name, eq, raw = line.partition("=")
        name, raw = name.strip(), raw.strip()
        if not eq or not name:
            raise Invalid(f"a settings filter is name=value, e.g. regularization=rgb; got {line[:60]!r}")
        if name not in DEFAULTS:
            raise Invalid(f"{name[:60]!r} is not a setting; the settings are "
                          f"{', '.join(sorted(DEFAULTS))}")
        try:
            out[name] = json.loads(raw)
        except ValueError:
            out[name] = raw
    return out


def _norm(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_norm(x) for x in v]
    return v


def same_value(job_value: Any, wanted: Any) -> bool:
    """Whether a job's setting is the filter's value (as JSON, or as its text)."""
    a, b = _norm(job_value), _norm(wanted)
    if isinstance(a, bool) or isinstance(b, bool):  # True == 1 in Python, not here
        return str(a).lower() == str(b).lower()
    return a == b or str(a) == str(b)


def find_jobs(session: Session, *, scene_id: str | None = None, status: str | None = None,
              prompt: str | None = None, settings: dict[str, Any] | None = None,
              limit: int = 200) -> list[JobStored]:
    """The newest jobs (at most ``limit``) on the scene, in the status, whose prompts contain the
    text (any case) and whose settings have every given value."""
    if status is not None and status not in JOB_STATUSES:
        raise Invalid(f"status must be one of {', '.join(JOB_STATUSES)}")
    q = select(Job).order_by(Job.created_at.desc(), Job.id).limit(SEARCH_WINDOW)
    if scene_id:
        q = q.where(Job.scene_id == scene_id)
    if status:
        q = q.where(Job.status == status)
    needle = (prompt or "").strip().lower()
    out = []
    for row in session.scalars(q):
        if needle and not any(needle in f"{k} {v}".lower() for k, v in row.prompts.items()):
            continue
        if settings and not all(k in row.settings and same_value(row.settings[k], v)
                                for k, v in settings.items()):
            continue
        out.append(JobStored.model_validate(row))
        if len(out) >= limit:
            break
    return out


def settings_diff(jobs: list[JobStored]) -> list[dict[str, Any]]:
    """Every setting of the jobs, in name order: each job's value and whether they differ."""
    names = sorted({k for j in jobs for k in j.settings})
    rows = []
    for name in names:
        values = [j.settings.get(name) for j in jobs]
        shown = [json.dumps(_norm(v)) if not isinstance(v, str) else v for v in values]
        rows.append({"name": name, "shown": shown, "differs": len(set(shown)) > 1})
    return rows
