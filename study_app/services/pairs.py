"""Pairs of a comparison: which succeeded jobs a study compares.

A comparison is setting A vs setting B, e.g. ``{"sampling": "lasst"}`` vs
``{"sampling": "text2mesh"}``. Its pairs are two *succeeded* jobs on the same scene, with the same
prompts and forbidden prompts, whose full settings are equal except for the compared key(s),
where one job has A's values and the other B's. The seed counts as a setting like any other (two
runs with different seeds are not a pair). Only the execution knobs the server chooses
(``SERVER_OWNED_SETTINGS``: device, threads, precision) are left out of the equality. When
several jobs qualify for the same side (re-runs), the most recently finished one is used, so a
scene, prompt set and setting context gives at most one pair per comparison, and a refresh never
adds a second pair to a context. Two jobs whose result meshes are the same bytes are no pair:
they are left out and listed by ``design_report``.
"""
from __future__ import annotations

import datetime as dt
import hashlib
import json
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from lasst.categories import resolve_category
from server.core.errors import Invalid
from server.core.models import Job
from server.core.storage import Storage
from server.jobs.job_settings import (SERVER_OWNED_SETTINGS, canonical, comparable_settings,
                                      full_settings)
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


def plain_description(prompts: dict[str, str]) -> str:
    """What a participant reads, as sentences: "Make the floor look like: wooden floor. Make the
    refrigerator look like: steel refrigerator." (categories in NYU40 names, sorted as in
    ``prompt_text``; a style image is named as such, never by its path)."""
    sentences = []
    for key, value in sorted((str(k), str(v)) for k, v in (prompts or {}).items()):
        try:
            name = resolve_category(key).name
        except ValueError:
            name = key
        if value.startswith("image:"):
            sentences.append(f"Make the {name} look like the style image.")
        else:
            text = value.strip()
            stop = "" if text.endswith((".", "!", "?")) else "."
            sentences.append(f"Make the {name} look like: {text}{stop}")
    return " ".join(sentences)


@dataclass
class PairSearch:
    """What pairing found for one comparison.

    ``pairs``: (job A, job B, context key); ``identical``: pairs left out because their two result
    meshes are the same bytes; ``unpaired``: every job with A's or B's value that is in no pair,
    with the reason (usually the one setting in which it differs from its nearest partner).
    """

    pairs: list[tuple[Job, Job, str]] = field(default_factory=list)
    identical: list[tuple[Job, Job]] = field(default_factory=list)
    unpaired: list[dict[str, Any]] = field(default_factory=list)


def context_key(scene_id: str, prompts: Any, forbidden: Any, rest: dict[str, Any]) -> str:
    """One hash per (scene, prompts, forbidden prompts, settings not compared)."""
    raw = canonical([scene_id, prompts, sorted(forbidden or []), rest])
    return hashlib.sha256(raw.encode("utf-8")).hexdigest()


def _file_digest(storage: Storage, key: str) -> str:
    h = hashlib.sha256()
    with storage.open(key) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _show(v: Any) -> str:
    return v if isinstance(v, str) else canonical(v)


def search_pairs(session: Session, setting_a: dict, setting_b: dict, storage: Storage) -> PairSearch:
    """Pair the succeeded jobs of one comparison and explain every job that did not pair."""
    keys = sorted(setting_a)
    groups: dict[str, dict[str, list[Job]]] = defaultdict(lambda: {"a": [], "b": []})
    sides: list[tuple[Job, str, dict[str, Any]]] = []
    out = PairSearch()
    jobs = session.scalars(select(Job).where(Job.status == "succeeded").order_by(Job.id)).all()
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
        rest = {k: v for k, v in s.items() if k not in keys}
        obj = storage.result_key(job.result_dir)
        if obj is None or not storage.exists(obj):
            out.unpaired.append({"job": job.id, "scene": job.scene_id, "side": side.upper(),
                                 "setting": None, "reason": "its result scene.obj is not in storage"})
            continue
        key = context_key(job.scene_id, job.prompts, job.forbidden, rest)
        groups[key][side].append(job)
        sides.append((job, side, rest))

    def latest(js: list[Job]) -> Job:
        epoch = dt.datetime.min.replace(tzinfo=dt.timezone.utc)
        return max(js, key=lambda j: (j.finished_at or j.created_at or epoch, j.id))

    digests: dict[str, str] = {}

    def digest(job: Job) -> str:
        if job.id not in digests:
            digests[job.id] = _file_digest(storage, storage.result_key(job.result_dir))
        return digests[job.id]

    used: set[str] = set()
    for key, g in groups.items():
        if not (g["a"] and g["b"]):
            continue
        ja, jb = latest(g["a"]), latest(g["b"])
        if digest(ja) == digest(jb):
            out.identical.append((ja, jb))
        else:
            out.pairs.append((ja, jb, key))
        used |= {ja.id, jb.id}
        for side, chosen in (("a", ja), ("b", jb)):
            for j in g[side]:
                if j.id != chosen.id:
                    used.add(j.id)
                    out.unpaired.append({"job": j.id, "scene": j.scene_id, "side": side.upper(),
                                         "setting": None,
                                         "reason": f"a later re-run ({chosen.id}) is used instead"})
    for job, side, rest in sides:
        if job.id in used:
            continue
        out.unpaired.append({"job": job.id, "scene": job.scene_id, "side": side.upper(),
                             **_why_unpaired(job, side, rest, sides)})
    out.pairs.sort(key=lambda t: (t[0].scene_id, t[0].id))
    return out


def _why_unpaired(job: Job, side: str, rest: dict[str, Any],
                  sides: list[tuple[Job, str, dict[str, Any]]]) -> dict[str, Any]:
    """The setting that kept ``job`` from its nearest partner on the other side."""
    other = "b" if side == "a" else "a"
    same_place = [(j, r) for j, s, r in sides if s == other and j.scene_id == job.scene_id
                  and canonical(j.prompts) == canonical(job.prompts)]
    if not same_place:
        return {"setting": None,
                "reason": f"no succeeded job with setting {other.upper()} on the same scene "
                          "and prompts"}
    best = None
    for j, r in same_place:
        diff = sorted(k for k in set(rest) | set(r) if rest.get(k) != r.get(k))
        if canonical(sorted(j.forbidden or [])) != canonical(sorted(job.forbidden or [])):
            diff = ["forbidden"] + diff
        if best is None or len(diff) < len(best[1]):
            best = (j, diff)
    j, diff = best
    if len(diff) == 1:
        k = diff[0]
        mine = _show(rest.get(k)) if k != "forbidden" else _show(sorted(job.forbidden or []))
        theirs = _show((j.settings or {}).get(k)) if k != "forbidden" else _show(
            sorted(j.forbidden or []))
        return {"setting": k, "reason": f"{k} differs from job {j.id} ({mine} vs {theirs})"}
    return {"setting": None, "reason": f"{len(diff)} settings differ from the nearest job "
                                       f"{j.id}: {', '.join(diff)}"}


def find_pairs(session: Session, setting_a: dict, setting_b: dict,
               storage: Storage) -> list[tuple[Job, Job]]:
    """(job with A, job with B) for every pair of succeeded jobs that differ only in A vs B."""
    return [(a, b) for a, b, _ in search_pairs(session, setting_a, setting_b, storage).pairs]


def _existing_contexts(session: Session, comparison_id: int, keys: list[str]) -> set[str]:
    contexts = set()
    for pair in session.scalars(select(Pair).where(Pair.comparison_id == comparison_id)).all():
        if pair.context_key:
            contexts.add(pair.context_key)
            continue
        job = session.get(Job, pair.job_a_id)  # a pair from before contexts were stored
        if job is not None:
            s = comparable_settings(job.settings)
            contexts.add(context_key(job.scene_id, job.prompts, job.forbidden,
                                     {k: v for k, v in s.items() if k not in keys}))
    return contexts


def add_pairs(session: Session, study: Study, storage: Storage) -> dict[str, int]:
    """Insert the pairs (and their asset tokens) of every comparison whose context is new.

    A context (scene, prompts, settings not compared) that already has a pair never gets a
    second one, even when a re-run of one side finished since.
    """
    added: dict[str, int] = {}
    for comp in study.comparisons:
        contexts = _existing_contexts(session, comp.id, sorted(comp.setting_a))
        n = 0
        for ja, jb, key in search_pairs(session, comp.setting_a, comp.setting_b, storage).pairs:
            if key in contexts:
                continue
            contexts.add(key)
            session.add(Pair(
                study_id=study.id, comparison_id=comp.id, scene_id=ja.scene_id,
                job_a_id=ja.id, job_b_id=jb.id, prompt=prompt_text(ja.prompts), context_key=key,
                asset_original=asset_token(session, study, scene_id=ja.scene_id),
                asset_a=asset_token(session, study, job_id=ja.id),
                asset_b=asset_token(session, study, job_id=jb.id),
            ))
            n += 1
        added[comp.name] = n
    session.flush()
    return added


def design_report(session: Session, study: Study, storage: Storage) -> dict[str, Any]:
    """What a researcher checks before running: pairs per comparison, jobs that did not pair
    and why, pairs left out for identical meshes, and warnings."""
    comps, warnings = [], []
    stored = dict(session.execute(select(Pair.comparison_id, func.count(Pair.id))
                                  .where(Pair.study_id == study.id)
                                  .group_by(Pair.comparison_id)).all())
    for comp in study.comparisons:
        found = search_pairs(session, comp.setting_a, comp.setting_b, storage)
        comps.append({
            "name": comp.name, "pairs": int(stored.get(comp.id, 0)),
            "unpaired_jobs": found.unpaired,
            "identical_meshes": [{"job_a": a.id, "job_b": b.id, "scene": a.scene_id}
                                 for a, b in found.identical],
        })
    total = sum(c["pairs"] for c in comps)
    need = study.group_size * study.groups_per_participant
    if total < need:
        groups = -(-total // study.group_size)
        warnings.append(
            f"a participant's {study.groups_per_participant} groups of {study.group_size} need "
            f"{need} pairs but the study has {total}: each participant ends after "
            f"{groups} group(s)")
    if total:
        for c in comps:
            if c["pairs"] == 0:
                warnings.append(f"comparison {c['name']!r} has no pair while others have some")
    for c in comps:
        if c["identical_meshes"]:
            warnings.append(f"comparison {c['name']!r}: {len(c['identical_meshes'])} pair(s) left "
                            "out because both meshes are identical")
    from study_app.services.design import repeat_report

    repeats, repeat_warnings = repeat_report(session, study)
    return {"comparisons": comps, "warnings": warnings + repeat_warnings, "repeats": repeats}


def setting_label(setting: dict[str, Any]) -> str:
    return "; ".join(f"{k}={v if isinstance(v, str) else canonical(v)}" for k, v in sorted(setting.items()))
