"""Study logic on the service's database: pairs, participants, group drawing, choices, results.

Every function takes a SQLAlchemy ``Session``; the routes are thin wrappers. Errors are
``StudyError`` subclasses carrying an HTTP status and one human sentence.

Pairs of a comparison (setting A vs setting B, e.g. ``{"sampling": "lasst"}`` vs
``{"sampling": "text2mesh"}``): two *succeeded* jobs on the same scene, with the same prompts and
forbidden prompts, whose full settings are equal except for the compared key(s), where one job
has A's values and the other B's. The seed counts as a setting like any other (two runs with
different seeds are not a pair). Only the execution knobs the server chooses
(``IGNORED_SETTINGS``: device, threads, precision) are left out of the equality. When several
jobs qualify for the same side (re-runs), the most recently finished one is used, so a scene,
prompt set and setting context gives at most one pair per comparison.
"""
from __future__ import annotations

import csv
import datetime as dt
import io
import json
import random
import secrets
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.models import Job, Scene
from server.db import utcnow
from server.schemas import SERVER_OWNED_SETTINGS
from study_app import assignment
from study_app.models import (Asset, Choice, Comparison, Group, Pair, Participant, Study, Trial,
                              new_token)
from study_app.stats import preference

# execution knobs the server picks per machine: they never make two jobs differ
IGNORED_SETTINGS = SERVER_OWNED_SETTINGS
DATASET_ORDER = ("scannet", "scenenn", "other")
CODE_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"  # no 0/O, 1/I

CHOICES_COLUMNS = [
    # The columns issue 4 asks for, in this order ...
    "participant", "group", "trial", "comparison", "scene", "dataset", "prompt",
    "left_setting", "right_setting", "chosen_setting", "chose_a", "response_ms", "created_at",
    # ... then bookkeeping that makes the file self-contained.
    "external_id", "is_catch", "chosen_side", "excluded", "pair", "left_job", "right_job",
]

DEFAULT_CONSENT = (
    "You are invited to take part in a study on how people judge colours and materials of 3D "
    "rooms. In each trial you see an original room and two edited versions of it, together with "
    "a short description. Look at the rooms (drag to orbit, scroll to zoom, right-drag to pan) "
    "and choose the version that fits the description better. There are no right or wrong "
    "answers. We record your choices, how long each one took and an anonymous participant code; "
    "nothing else about you. You may stop at any time; the data collected until then may be "
    "used. By clicking \u201cI agree\u201d you confirm that you are at least 18 years old and "
    "agree to take part."
)


class StudyError(Exception):
    status_code = 422

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class NotFound(StudyError):
    status_code = 404


class Conflict(StudyError):
    status_code = 409


# --- settings and pairs ---------------------------------------------------------------------------
def _stylize_settings():
    try:
        from lasst.settings import StylizeSettings
    except ImportError:  # pragma: no cover - the library ships with the service
        return None
    return StylizeSettings


def _canon(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def normalise_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """A job's settings with every default filled in, tuples as lists, server knobs removed."""
    cls = _stylize_settings()
    full = dict(settings or {})
    if cls is not None:
        try:
            full = cls.from_dict({k: v for k, v in full.items()}).to_dict()
        except (ValueError, TypeError):
            full = dict(settings or {})
    return {k: json.loads(_canon(v)) for k, v in full.items() if k not in IGNORED_SETTINGS}


def validate_comparison(setting_a: dict[str, Any], setting_b: dict[str, Any]) -> tuple[dict, dict]:
    """Check a comparison's two settings and return them normalised (raises ``StudyError``)."""
    if not setting_a or not setting_b:
        raise StudyError("setting_a and setting_b must each name at least one setting")
    if set(setting_a) != set(setting_b):
        raise StudyError("setting_a and setting_b must set the same keys, got "
                         f"{sorted(setting_a)} and {sorted(setting_b)}")
    bad = sorted(k for k in setting_a if k in IGNORED_SETTINGS)
    if bad:
        raise StudyError(f"{', '.join(bad)} cannot be compared: the server chooses it")
    cls = _stylize_settings()
    out = []
    for label, s in (("setting_a", setting_a), ("setting_b", setting_b)):
        if cls is not None:
            try:
                full = cls.from_dict(dict(s)).to_dict()
            except (ValueError, TypeError) as exc:
                raise StudyError(f"{label}: {exc}") from exc
            out.append({k: json.loads(_canon(full[k])) for k in s})
        else:  # pragma: no cover
            out.append({k: json.loads(_canon(v)) for k, v in s.items()})
    if out[0] == out[1]:
        raise StudyError("setting_a and setting_b are identical: nothing to compare")
    return out[0], out[1]


def prompt_text(prompts: dict[str, str]) -> str:
    """What a participant reads: the prompt, or ``category: prompt`` lines joined by '; '."""
    def show(p: str) -> str:
        return "(a style image)" if str(p).startswith("image:") else str(p)
    items = sorted((str(k), show(v)) for k, v in (prompts or {}).items())
    if len(items) == 1:
        return items[0][1]
    return "; ".join(f"{k}: {v}" for k, v in items)


def result_obj_path(job: Job, data_dir: Path) -> Path | None:
    if not job.result_dir:
        return None
    p = Path(job.result_dir)
    if not p.is_absolute():
        p = data_dir / p
    return p / "scene.obj"


def find_pairs(session: Session, setting_a: dict, setting_b: dict,
               data_dir: Path) -> list[tuple[Job, Job]]:
    """(job with A, job with B) for every pair of succeeded jobs that differ only in A vs B."""
    keys = sorted(setting_a)
    groups: dict[tuple, dict[str, list[Job]]] = defaultdict(lambda: {"a": [], "b": []})
    jobs = session.scalars(select(Job).where(Job.status == "succeeded")).all()
    for job in jobs:
        s = normalise_settings(job.settings)
        if any(k not in s for k in keys):
            continue
        picked = {k: s[k] for k in keys}
        if picked == setting_a:
            side = "a"
        elif picked == setting_b:
            side = "b"
        else:
            continue
        obj = result_obj_path(job, data_dir)
        if obj is None or not obj.is_file():
            continue
        rest = {k: v for k, v in s.items() if k not in keys}
        key = (job.scene_id, _canon(job.prompts), _canon(sorted(job.forbidden or [])), _canon(rest))
        groups[key][side].append(job)

    def latest(js: list[Job]) -> Job:
        epoch = dt.datetime.min.replace(tzinfo=dt.timezone.utc)
        return max(js, key=lambda j: (j.finished_at or j.created_at or epoch, j.id))

    pairs = [(latest(g["a"]), latest(g["b"])) for g in groups.values() if g["a"] and g["b"]]
    pairs.sort(key=lambda ab: (ab[0].scene_id, ab[0].id))
    return pairs


def _asset(session: Session, study: Study, *, job_id: str | None = None,
           scene_id: str | None = None) -> str:
    cond = Asset.job_id == job_id if job_id else Asset.scene_id == scene_id
    token = session.scalar(select(Asset.token).where(Asset.study_id == study.id, cond))
    if token:
        return token
    a = Asset(token=new_token(), study_id=study.id, job_id=job_id, scene_id=scene_id)
    session.add(a)
    session.flush()
    return a.token


def add_pairs(session: Session, study: Study, data_dir: Path) -> dict[str, int]:
    """Insert the pairs (and their asset tokens) of every comparison not yet in the study."""
    added: dict[str, int] = {}
    for comp in study.comparisons:
        existing = set(session.execute(
            select(Pair.job_a_id, Pair.job_b_id).where(Pair.comparison_id == comp.id)).all())
        n = 0
        for ja, jb in find_pairs(session, comp.setting_a, comp.setting_b, data_dir):
            if (ja.id, jb.id) in existing:
                continue
            session.add(Pair(
                study_id=study.id, comparison_id=comp.id, scene_id=ja.scene_id,
                job_a_id=ja.id, job_b_id=jb.id, prompt=prompt_text(ja.prompts),
                asset_original=_asset(session, study, scene_id=ja.scene_id),
                asset_a=_asset(session, study, job_id=ja.id),
                asset_b=_asset(session, study, job_id=jb.id),
            ))
            n += 1
        added[comp.name] = n
    session.flush()
    return added


def create_study(session: Session, spec: Any, data_dir: Path) -> tuple[Study, dict[str, int]]:
    """Create a study from a validated ``StudyCreate``; pairs are gathered at once."""
    names = [c.name for c in spec.comparisons]
    if len(set(names)) != len(names):
        raise StudyError("comparison names must be unique within a study")
    comps = []
    for i, c in enumerate(spec.comparisons):
        try:
            a, b = validate_comparison(c.setting_a, c.setting_b)
        except StudyError as exc:
            raise StudyError(f"comparison {c.name!r}: {exc.message}") from exc
        comps.append(Comparison(position=i, name=c.name, setting_a=a, setting_b=b))
    study = Study(
        name=spec.name, title=spec.title, consent_text=spec.consent_text or DEFAULT_CONSENT,
        group_size=spec.group_size, groups_per_participant=spec.groups_per_participant,
        catch_trials=spec.catch_trials, exclusion_enabled=spec.exclusion.enabled,
        max_catch_failure_rate=spec.exclusion.max_catch_failure_rate,
        completion_code=spec.completion_code, comparisons=comps,
    )
    session.add(study)
    session.flush()
    added = add_pairs(session, study, data_dir)
    if sum(added.values()) == 0 and not spec.allow_empty:
        session.rollback()
        raise StudyError(
            "no pairs found for any comparison: a pair needs two succeeded jobs on the same "
            "scene with the same prompts whose settings differ only in the compared key(s) "
            "(set allow_empty to create the study anyway and add pairs later)")
    session.commit()
    return study, added


def get_study(session: Session, study_id: str) -> Study:
    study = session.get(Study, study_id) if len(study_id) <= 36 else None
    if study is None:
        raise NotFound("no such study")
    return study


def setting_label(setting: dict[str, Any]) -> str:
    return "; ".join(f"{k}={v if isinstance(v, str) else _canon(v)}" for k, v in sorted(setting.items()))


# --- participants ---------------------------------------------------------------------------------
def _random_code(n: int = 10) -> str:
    raw = "".join(secrets.choice(CODE_ALPHABET) for _ in range(n))
    return f"{raw[:5]}-{raw[5:]}" if n == 10 else raw


def normalise_code(code: str) -> str:
    raw = "".join(ch for ch in (code or "").upper() if ch.isalnum())
    return f"{raw[:5]}-{raw[5:]}" if len(raw) == 10 else raw


def find_participant(session: Session, study: Study, code: str | None) -> Participant | None:
    if not code:
        return None
    return session.scalar(select(Participant).where(
        Participant.study_id == study.id, Participant.code == normalise_code(code)))


def find_external(session: Session, study: Study, external_id: str | None) -> Participant | None:
    if not external_id:
        return None
    return session.scalar(select(Participant).where(
        Participant.study_id == study.id, Participant.external_id == external_id))


def enrol(session: Session, study: Study, external_id: str | None = None,
          user_agent: str | None = None) -> Participant:
    """A new consenting participant (or the existing one with this external id)."""
    if external_id is not None:
        external_id = external_id.strip()
        if not external_id or len(external_id) > 255:
            raise StudyError("the participant id in the link must be 1 to 255 characters")
        existing = find_external(session, study, external_id)
        if existing is not None:
            return existing
    for _ in range(5):
        p = Participant(study_id=study.id, code=_random_code(), external_id=external_id,
                        completion_code=study.completion_code or _random_code(8),
                        user_agent=(user_agent or "")[:512] or None)
        session.add(p)
        try:
            session.commit()
            return p
        except IntegrityError:
            session.rollback()
            if external_id is not None:
                existing = find_external(session, study, external_id)
                if existing is not None:
                    return existing
    raise Conflict("could not allocate a participant code, please retry")  # pragma: no cover


# --- groups and trials ----------------------------------------------------------------------------
@dataclass
class State:
    kind: str                   # "trial" | "break" | "done" | "empty" (no pair in the study yet)
    trial: Trial | None = None
    group: Group | None = None
    position: int = 0           # 1-based position of the trial in its group
    group_trials: int = 0


def _latest_group(session: Session, participant: Participant) -> Group | None:
    return session.scalar(select(Group).where(Group.participant_id == participant.id)
                          .order_by(Group.index.desc()).limit(1))


def _open_trial(session: Session, group: Group) -> Trial | None:
    return session.scalar(
        select(Trial).outerjoin(Choice, Choice.trial_id == Trial.id)
        .where(Trial.group_id == group.id, Choice.id.is_(None))
        .order_by(Trial.position).limit(1))


def _seen_pairs(session: Session, participant: Participant) -> set[int]:
    return set(session.scalars(select(Trial.pair_id).where(
        Trial.participant_id == participant.id, Trial.is_catch.is_(False))).all())


def _pairs_left(session: Session, study: Study, participant: Participant) -> int:
    total = session.scalar(select(func.count()).select_from(Pair).where(Pair.study_id == study.id))
    return int(total or 0) - len(_seen_pairs(session, participant))


def draw_next_group(session: Session, study: Study, participant: Participant,
                    rng: random.Random | None = None) -> Group | None:
    """Give the participant their next group (None when they have no group left).

    Serialised per study: the first statement of the transaction is an UPDATE of the study row,
    which holds a row lock on PostgreSQL and the write lock on SQLite until the commit, so the
    assignment counters are read and bumped by one participant at a time. Idempotent: when the
    latest group still has open trials, that group is returned and nothing is drawn.
    """
    rng = rng or random.SystemRandom()
    session.commit()  # end any read transaction: the lock must be the first statement
    session.execute(update(Study).where(Study.id == study.id)
                    .values(draw_seq=Study.draw_seq + 1))
    try:
        latest = _latest_group(session, participant)
        if latest is not None and _open_trial(session, latest) is not None:
            session.commit()
            return latest
        done = latest.index if latest else 0
        if done >= study.groups_per_participant:
            session.commit()
            return None
        rows = session.execute(select(Pair.id, Pair.assigned_count)
                               .where(Pair.study_id == study.id)).all()
        counts = {pid: c for pid, c in rows}
        drawn = assignment.draw_group(counts, _seen_pairs(session, participant),
                                      study.group_size, rng, catch_pool=sorted(counts),
                                      catch_trials=study.catch_trials)
        if not drawn:
            session.commit()
            return None
        group = Group(participant_id=participant.id, index=done + 1, size=len(drawn))
        session.add(group)
        session.flush()
        for pos, t in enumerate(drawn, 1):
            session.add(Trial(token=new_token(), group_id=group.id, participant_id=participant.id,
                              position=pos, pair_id=t.pair, is_catch=t.is_catch,
                              a_on_left=t.a_on_left))
        regular = [t.pair for t in drawn if not t.is_catch]
        if regular:
            session.execute(update(Pair).where(Pair.id.in_(regular))
                            .values(assigned_count=Pair.assigned_count + 1))
        session.commit()
        return group
    except IntegrityError:
        session.rollback()
        return _latest_group(session, participant)
    except BaseException:
        session.rollback()
        raise


def state(session: Session, study: Study, participant: Participant,
          rng: random.Random | None = None) -> State:
    """Where the participant stands: an open trial, a break between groups, or done."""
    group = _latest_group(session, participant)
    if group is None:
        group = draw_next_group(session, study, participant, rng)
        if group is None:  # the study has no pair yet: nothing to do, and not "finished"
            return State("empty")
    trial = _open_trial(session, group)
    if trial is not None:
        return State("trial", trial, group, trial.position, group.size)
    if group.index >= study.groups_per_participant or _pairs_left(session, study, participant) <= 0:
        return _finish(session, participant, group)
    return State("break", None, group, group.size, group.size)


def _finish(session: Session, participant: Participant, group: Group | None = None) -> State:
    if participant.finished_at is None:
        participant.finished_at = utcnow()
        session.commit()
    return State("done", None, group)


def mark_shown(session: Session, trial: Trial) -> None:
    if trial.first_shown_at is None:
        trial.first_shown_at = utcnow()
        session.commit()


def trial_view(session: Session, study: Study, trial: Trial) -> dict[str, Any]:
    """What the trial page needs: opaque asset tokens per viewport and the prompt."""
    pair = session.get(Pair, trial.pair_id)
    if trial.is_catch:
        a, b = pair.asset_a, pair.asset_original
    else:
        a, b = pair.asset_a, pair.asset_b
    left, right = (a, b) if trial.a_on_left else (b, a)
    return {"original": pair.asset_original, "left": left, "right": right, "prompt": pair.prompt}


def record_choice(session: Session, participant: Participant, trial_token: str, side: str,
                  response_ms: int | None) -> tuple[Choice, bool]:
    """Store the participant's choice for one of *their* trials, once.

    Returns ``(choice, created)``; a repeated post (double click, resubmit, retry) returns the
    stored choice with ``created=False`` and changes nothing. A trial token that is unknown or
    belongs to someone else is a ``NotFound`` (the same answer in both cases).
    """
    if side not in ("left", "right"):
        raise StudyError("side must be 'left' or 'right'")
    if response_ms is not None and not (0 <= response_ms <= 7 * 24 * 3600 * 1000):
        raise StudyError("response_ms must be between 0 and one week")
    trial = session.scalar(select(Trial).where(Trial.token == trial_token,
                                               Trial.participant_id == participant.id))
    if trial is None:
        raise NotFound("no such trial for this participant")
    existing = session.scalar(select(Choice).where(Choice.trial_id == trial.id))
    if existing is not None:
        return existing, False
    if response_ms is None and trial.first_shown_at is not None:
        response_ms = int((utcnow() - trial.first_shown_at).total_seconds() * 1000)
    chose_a = (side == "left") == trial.a_on_left
    choice = Choice(trial_id=trial.id, participant_id=participant.id, side=side,
                    chose_a=chose_a, response_ms=response_ms)
    session.add(choice)
    try:
        session.commit()
        return choice, True
    except IntegrityError:
        session.rollback()
        existing = session.scalar(select(Choice).where(Choice.trial_id == trial.id))
        if existing is None:  # pragma: no cover - a different integrity problem
            raise
        return existing, False


# --- results --------------------------------------------------------------------------------------
def _choice_records(session: Session, study: Study) -> list[dict[str, Any]]:
    q = (select(Choice, Trial, Group, Participant, Pair, Comparison, Scene)
         .join(Trial, Choice.trial_id == Trial.id)
         .join(Group, Trial.group_id == Group.id)
         .join(Participant, Trial.participant_id == Participant.id)
         .join(Pair, Trial.pair_id == Pair.id)
         .join(Comparison, Pair.comparison_id == Comparison.id)
         .join(Scene, Pair.scene_id == Scene.id)
         .where(Participant.study_id == study.id)
         .order_by(Participant.id, Group.index, Trial.position))
    out = []
    for ch, tr, gr, pa, pr, co, sc in session.execute(q).all():
        if tr.is_catch:
            a_label, b_label, comp = "stylised", "original", "catch trial"
            a_job, b_job = pr.job_a_id, ""
        else:
            a_label, b_label, comp = setting_label(co.setting_a), setting_label(co.setting_b), co.name
            a_job, b_job = pr.job_a_id, pr.job_b_id
        left, right = (a_label, b_label) if tr.a_on_left else (b_label, a_label)
        left_job, right_job = (a_job, b_job) if tr.a_on_left else (b_job, a_job)
        out.append({
            "participant": pa.code, "participant_id": pa.id, "group": gr.index,
            "trial": tr.position, "comparison": comp, "comparison_id": co.id,
            "scene": sc.id, "dataset": sc.dataset, "prompt": pr.prompt,
            "left_setting": left, "right_setting": right,
            "chosen_setting": left if ch.side == "left" else right,
            "chose_a": bool(ch.chose_a), "response_ms": ch.response_ms,
            "created_at": ch.created_at, "external_id": pa.external_id or "",
            "is_catch": bool(tr.is_catch), "chosen_side": ch.side, "pair": pr.id,
            "left_job": left_job, "right_job": right_job,
        })
    return out


def participant_quality(session: Session, study: Study, records: Sequence[dict] | None = None,
                        apply_exclusion: bool | None = None) -> list[dict[str, Any]]:
    """Catch-trial failure rate of every participant and whether the exclusion rule drops them.

    Rule: a participant is excluded when exclusion is on, they answered at least one catch
    trial, and the share of catch trials they failed (picked the unedited room) is above the
    study's ``max_catch_failure_rate``.
    """
    apply_exclusion = study.exclusion_enabled if apply_exclusion is None else apply_exclusion
    records = _choice_records(session, study) if records is None else records
    people = session.scalars(select(Participant).where(Participant.study_id == study.id)
                             .order_by(Participant.id)).all()
    stats = {p.id: {"answered": 0, "catch": 0, "failed": 0} for p in people}
    for r in records:
        s = stats[r["participant_id"]]
        s["answered"] += 1
        if r["is_catch"]:
            s["catch"] += 1
            s["failed"] += 0 if r["chose_a"] else 1
    out = []
    for p in people:
        s = stats[p.id]
        rate = s["failed"] / s["catch"] if s["catch"] else None
        excluded = bool(apply_exclusion and rate is not None and rate > study.max_catch_failure_rate)
        out.append({"participant": p.code, "external_id": p.external_id, "answered": s["answered"],
                    "catch_trials": s["catch"], "catch_failed": s["failed"],
                    "catch_failure_rate": rate, "excluded": excluded,
                    "finished": p.finished_at is not None,
                    "consented_at": p.consented_at.isoformat()})
    return out


def choices_csv(session: Session, study: Study, apply_exclusion: bool | None = None) -> str:
    records = _choice_records(session, study)
    quality = participant_quality(session, study, records, apply_exclusion)
    excluded = {q["participant"] for q in quality if q["excluded"]}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CHOICES_COLUMNS)
    for r in records:
        row = dict(r)
        row["chose_a"] = int(r["chose_a"])
        row["is_catch"] = int(r["is_catch"])
        row["excluded"] = int(r["participant"] in excluded)
        row["created_at"] = r["created_at"].isoformat()
        row["response_ms"] = "" if r["response_ms"] is None else r["response_ms"]
        w.writerow([row[c] for c in CHOICES_COLUMNS])
    return buf.getvalue()


def study_datasets(session: Session, study: Study) -> list[str]:
    found = set(session.scalars(select(Scene.dataset).join(Pair, Pair.scene_id == Scene.id)
                                .where(Pair.study_id == study.id)).all())
    return [d for d in DATASET_ORDER if d in found] + sorted(found - set(DATASET_ORDER))


def results(session: Session, study: Study, apply_exclusion: bool | None = None) -> dict[str, Any]:
    """The paper's Table 1: per comparison and dataset, the rate of choosing A, n, Wilson 95%
    interval and exact two-sided binomial p-value (H0: 50%), after the exclusion rule."""
    apply_exclusion = study.exclusion_enabled if apply_exclusion is None else apply_exclusion
    records = _choice_records(session, study)
    quality = participant_quality(session, study, records, apply_exclusion)
    excluded = {q["participant"] for q in quality if q["excluded"]}
    datasets = study_datasets(session, study)
    columns = datasets + ["all"]
    counts: dict[tuple[int, str], list[int]] = defaultdict(lambda: [0, 0])
    for r in records:
        if r["is_catch"] or r["participant"] in excluded:
            continue
        for col in (r["dataset"], "all"):
            c = counts[(r["comparison_id"], col)]
            c[0] += int(r["chose_a"])
            c[1] += 1
    table = []
    for comp in study.comparisons:
        cells = {col: preference(*counts.get((comp.id, col), (0, 0))).to_dict() for col in columns}
        table.append({"comparison": comp.name, "setting_a": comp.setting_a,
                      "setting_b": comp.setting_b, "cells": cells})
    return {
        "study": study.id, "name": study.name, "datasets": datasets, "columns": columns,
        "exclusion": {
            "applied": bool(apply_exclusion),
            "rule": ("participants whose catch-trial failure rate is above "
                     f"{study.max_catch_failure_rate:g} are left out"),
            "max_catch_failure_rate": study.max_catch_failure_rate,
            "excluded_participants": sorted(excluded),
        },
        "table": table, "participants": quality,
    }


RESULT_FIELDS = ("rate_a", "n", "k", "ci_low", "ci_high", "p_value")


def results_csv(res: dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["comparison", "setting_a", "setting_b"]
    for col in res["columns"]:
        header += [f"{col}_{f}" for f in RESULT_FIELDS]
    w.writerow(header)
    for row in res["table"]:
        line = [row["comparison"], setting_label(row["setting_a"]), setting_label(row["setting_b"])]
        for col in res["columns"]:
            cell = row["cells"][col]
            line += ["" if cell[f] is None else (repr(cell[f]) if isinstance(cell[f], float) else cell[f])
                     for f in RESULT_FIELDS]
        w.writerow(line)
    return buf.getvalue()


def study_detail(session: Session, study: Study) -> dict[str, Any]:
    """``GET /studies/{id}``: settings, comparisons, pairs, participants and choices so far."""
    judged = dict(session.execute(
        select(Trial.pair_id, func.count(Choice.id)).join(Choice, Choice.trial_id == Trial.id)
        .join(Participant, Trial.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Trial.is_catch.is_(False))
        .group_by(Trial.pair_id)).all())
    pairs = session.execute(select(Pair, Scene.dataset).join(Scene, Pair.scene_id == Scene.id)
                            .where(Pair.study_id == study.id).order_by(Pair.id)).all()
    comp_names = {c.id: c.name for c in study.comparisons}
    per_comp: dict[str, int] = defaultdict(int)
    for p, _ in pairs:
        per_comp[comp_names[p.comparison_id]] += 1
    total_choices = session.scalar(
        select(func.count(Choice.id)).join(Participant, Choice.participant_id == Participant.id)
        .where(Participant.study_id == study.id)) or 0
    return {
        **study_summary(study),
        "comparisons": [{"name": c.name, "setting_a": c.setting_a, "setting_b": c.setting_b,
                         "pairs": per_comp.get(c.name, 0)} for c in study.comparisons],
        "pairs": [{"id": p.id, "comparison": comp_names[p.comparison_id], "scene": p.scene_id,
                   "dataset": ds, "prompt": p.prompt, "job_a": p.job_a_id, "job_b": p.job_b_id,
                   "assigned": p.assigned_count, "judged": int(judged.get(p.id, 0))}
                  for p, ds in pairs],
        "participants": participant_quality(session, study),
        "choices": int(total_choices),
        "choices_by_comparison": {c.name: sum(int(judged.get(p.id, 0)) for p, _ in pairs
                                              if p.comparison_id == c.id)
                                  for c in study.comparisons},
    }


def study_summary(study: Study) -> dict[str, Any]:
    return {
        "id": study.id, "name": study.name, "title": study.title,
        "group_size": study.group_size, "groups_per_participant": study.groups_per_participant,
        "catch_trials": study.catch_trials,
        "exclusion": {"enabled": study.exclusion_enabled,
                      "max_catch_failure_rate": study.max_catch_failure_rate},
        "completion_code": study.completion_code,
        "participant_url": f"/study/{study.id}",
        "created_at": study.created_at.isoformat() if study.created_at else None,
    }


# --- viewer assets --------------------------------------------------------------------------------
def asset_file(session: Session, study: Study, token: str, data_dir: Path) -> Path:
    """The gzip-compressed GLB of one asset token, built on first use and cached on disk.

    A result asset is converted from the job's ``scene.obj``; an original asset from the
    scene's uploaded mesh (read with ``lasst.scene.load_scene``, which knows every layout).
    """
    from study_app import export

    if not token or len(token) > 32 or not all(c in "0123456789abcdef" for c in token):
        raise NotFound("no such asset")
    asset = session.get(Asset, token)
    if asset is None or asset.study_id != study.id:
        raise NotFound("no such asset")
    out = data_dir / "study_cache" / f"{token}.glb.gz"
    if out.is_file():
        return out
    if asset.job_id is not None:
        job = session.get(Job, asset.job_id)
        obj = result_obj_path(job, data_dir) if job is not None else None
        if obj is None or not obj.is_file():
            raise NotFound("the result behind this asset is no longer on disk")
        return export.obj_to_glb_gz(obj, out)
    scene = session.get(Scene, asset.scene_id)
    if scene is None:
        raise NotFound("no such asset")
    mesh = Path(scene.mesh_path)
    if not mesh.is_absolute():
        mesh = data_dir / mesh
    from lasst.scene import load_scene

    loaded = load_scene(mesh)
    export.write_gz_atomic(out, export.glb_bytes(loaded.vertices, loaded.faces, loaded.colors))
    return out
