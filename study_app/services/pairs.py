"""Pairs of a comparison: which succeeded jobs a study compares.

A comparison is setting A vs setting B, e.g. ``{"sampling": "lasst"}`` vs
``{"sampling": "text2mesh"}``. Its pairs are two *succeeded* jobs on the same scene, with the same
prompts and forbidden prompts, whose full settings are equal except for the compared key(s),
where one job has A's values and the other B's. The seed counts as a setting like any other (two
runs with different seeds are not a pair). Only the execution knobs the server chooses
(``SERVER_OWNED_SETTINGS``: device, threads, precision) are left out of the equality. When
several jobs qualify for the same side (re-runs), the most recently finished one is used, so a
scene, prompt set and setting context gives at most one pair per comparison.
"""
from __future__ import annotations

import datetime as dt
import json
from collections import defaultdict
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.errors import Invalid
from server.core.job_settings import (SERVER_OWNED_SETTINGS, canonical, comparable_settings,
                                      full_settings)
from server.core.models import Job
from server.core.storage import Storage
from study_app.models import Pair, Study
from study_app.services.assets import asset_token


def validate_comparison(setting_a: dict[str, Any], setting_b: dict[str, Any]) -> tuple[dict, dict]:
    """Check a comparison's two settings and return them normalised (raises ``Invalid``)."""
    if not setting_a or not setting_b:
        raise Invalid("setting_a and setting_b must each name at least one setting")
    if set(setting_a) != set(setting_b):
        raise Invalid("setting_a and setting_b must set the same keys, got "
                      f"{sorted(setting_a)} and {sorted(setting_b)}")
    bad = sorted(k for k in setting_a if k in SERVER_OWNED_SETTINGS)
    if bad:
        raise Invalid(f"{', '.join(bad)} cannot be compared: the server chooses it")
    out = []
    for label, s in (("setting_a", setting_a), ("setting_b", setting_b)):
        try:
            full = full_settings(s)
        except Invalid as exc:
            raise Invalid(f"{label}: {exc.detail}") from exc
        out.append({k: json.loads(canonical(full[k])) for k in s})
    if out[0] == out[1]:
        raise Invalid("setting_a and setting_b are identical: nothing to compare")
    return out[0], out[1]


def prompt_text(prompts: dict[str, str]) -> str:
    """What a participant reads: the prompt, or ``category: prompt`` lines joined by '; '."""
    def show(p: str) -> str:
        return "(a style image)" if str(p).startswith("image:") else str(p)
    items = sorted((str(k), show(v)) for k, v in (prompts or {}).items())
    if len(items) == 1:
        return items[0][1]
    return "; ".join(f"{k}: {v}" for k, v in items)


def find_pairs(session: Session, setting_a: dict, setting_b: dict,
               storage: Storage) -> list[tuple[Job, Job]]:
    """(job with A, job with B) for every pair of succeeded jobs that differ only in A vs B."""
    keys = sorted(setting_a)
    groups: dict[tuple, dict[str, list[Job]]] = defaultdict(lambda: {"a": [], "b": []})
    jobs = session.scalars(select(Job).where(Job.status == "succeeded")).all()
    for job in jobs:
        s = comparable_settings(job.settings)
        if any(k not in s for k in keys):
            continue
        picked = {k: s[k] for k in keys}
        if picked == setting_a:
            side = "a"
        elif picked == setting_b:
            side = "b"
        else:
            continue
        obj = storage.result_key(job.result_dir)
        if obj is None or not storage.exists(obj):
            continue
        rest = {k: v for k, v in s.items() if k not in keys}
        key = (job.scene_id, canonical(job.prompts), canonical(sorted(job.forbidden or [])), canonical(rest))
        groups[key][side].append(job)

    def latest(js: list[Job]) -> Job:
        epoch = dt.datetime.min.replace(tzinfo=dt.timezone.utc)
        return max(js, key=lambda j: (j.finished_at or j.created_at or epoch, j.id))

    pairs = [(latest(g["a"]), latest(g["b"])) for g in groups.values() if g["a"] and g["b"]]
    pairs.sort(key=lambda ab: (ab[0].scene_id, ab[0].id))
    return pairs


def add_pairs(session: Session, study: Study, storage: Storage) -> dict[str, int]:
    """Insert the pairs (and their asset tokens) of every comparison not yet in the study."""
    added: dict[str, int] = {}
    for comp in study.comparisons:
        existing = set(session.execute(
            select(Pair.job_a_id, Pair.job_b_id).where(Pair.comparison_id == comp.id)).all())
        n = 0
        for ja, jb in find_pairs(session, comp.setting_a, comp.setting_b, storage):
            if (ja.id, jb.id) in existing:
                continue
            session.add(Pair(
                study_id=study.id, comparison_id=comp.id, scene_id=ja.scene_id,
                job_a_id=ja.id, job_b_id=jb.id, prompt=prompt_text(ja.prompts),
                asset_original=asset_token(session, study, scene_id=ja.scene_id),
                asset_a=asset_token(session, study, job_id=ja.id),
                asset_b=asset_token(session, study, job_id=jb.id),
            ))
            n += 1
        added[comp.name] = n
    session.flush()
    return added


def setting_label(setting: dict[str, Any]) -> str:
    return "; ".join(f"{k}={v if isinstance(v, str) else canonical(v)}" for k, v in sorted(setting.items()))
