"""The study's results: every choice as a record, participants' catch-trial quality, the paper's
Table 1 and the CSV exports."""
from __future__ import annotations

import math
import statistics
from collections import defaultdict
from typing import Any, Sequence

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from lasst.experiments.csvfile import csv_lines

from server.core.memo import ChangeCache
from server.core.models import DATASETS, Job, Scene
from server.jobs.job_settings import comparable_settings
from study_app.models import Choice, Comparison, Group, Pair, Participant, Study, Trial
from study_app.services.pairs import setting_label
from study_app.stats import (BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, bradley_terry_bootstrap,
                             majority_share, participant_bootstrap, preference)

CHOICES_COLUMNS = [
    # What each choice compared and chose, in this order ...
    "participant", "group", "trial", "comparison", "scene", "dataset", "prompt",
    "left_setting", "right_setting", "chosen_setting", "chose_a", "response_ms", "created_at",
    # ... then bookkeeping that makes the file self-contained.
    "external_id", "is_catch", "chosen_side", "excluded", "pair", "left_job", "right_job",
    # ... and, added later (appended so that older readers keep their columns):
    "first_shown_at", "platform_study_id", "platform_session_id",
    # 1: the trial page was served again (reload, return) so the response time spans that.
    "response_spans_resume",
]

PARTICIPANTS_COLUMNS = [
    "participant", "external_id", "platform_study_id", "platform_session_id", "started_at",
    "finished_at", "duration_s", "answered", "catch_trials", "catch_failed", "catch_failure_rate",
    "excluded", "finished",
    "practice_done", "median_response_ms", "left_choice_rate", "excluded_by", "no_webgl",
]

def _choice_records(session: Session, study: Study) -> list[dict[str, Any]]:
    q = (select(Choice, Trial, Group, Participant, Pair, Comparison, Scene)
         .join(Trial, Choice.trial_id == Trial.id)
         .join(Group, Trial.group_id == Group.id)
         .join(Participant, Trial.participant_id == Participant.id)
         .join(Pair, Trial.pair_id == Pair.id)
         .join(Comparison, Pair.comparison_id == Comparison.id)
         .join(Scene, Pair.scene_id == Scene.id)
         .where(Participant.study_id == study.id, Participant.is_preview.is_(False))
         .order_by(Participant.id, Group.index, Trial.position))
    out = []
    for ch, tr, gr, pa, pr, co, sc in session.execute(q).all():
        if tr.is_catch:
            a_label, b_label, comp = "stylised", "original", "catch trial"
            a_job, b_job = (pr.job_b_id if tr.catch_shows_b else pr.job_a_id), ""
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
            "left_job": left_job, "right_job": right_job, "first_shown_at": tr.first_shown_at,
            "platform_study_id": pa.platform_study_id or "",
            "platform_session_id": pa.platform_session_id or "",
            "response_spans_resume": bool(tr.shown_again),
            "a_label": a_label, "b_label": b_label, "job_a": pr.job_a_id, "job_b": pr.job_b_id,
        })
    return out


def participant_quality(session: Session, study: Study, records: Sequence[dict] | None = None,
                        apply_exclusion: bool | None = None) -> list[dict[str, Any]]:
    """Every participant's quality and whether they are left out of the results.

    Rule: a participant is excluded when exclusion is on, they answered at least one catch
    trial, and the share of catch trials they failed (picked the unedited room) is above the
    study's ``max_catch_failure_rate``. With exclusion applied, an admin's decision
    (``excluded_by_admin``) overrides the rule either way; without, nobody is left out.
    ``excluded_by`` says what left a participant out ("admin", "catch trials").
    Also: the share of regular choices on the left, the median response time, the practice.
    """
    apply_exclusion = study.exclusion_enabled if apply_exclusion is None else apply_exclusion
    records = _choice_records(session, study) if records is None else records
    people = session.scalars(select(Participant).where(Participant.study_id == study.id,
                                                       Participant.is_preview.is_(False))
                             .order_by(Participant.id)).all()
    stats = {p.id: {"answered": 0, "catch": 0, "failed": 0, "regular": 0, "left": 0, "ms": []}
             for p in people}
    groups = dict(session.execute(
        select(Group.participant_id, func.count(Group.id))
        .join(Participant, Group.participant_id == Participant.id)
        .where(Participant.study_id == study.id).group_by(Group.participant_id)).all())
    for r in records:
        s = stats[r["participant_id"]]
        s["answered"] += 1
        if r["response_ms"] is not None:
            s["ms"].append(r["response_ms"])
        if r["is_catch"]:
            s["catch"] += 1
            s["failed"] += 0 if r["chose_a"] else 1
        else:
            s["regular"] += 1
            s["left"] += r["chosen_side"] == "left"
    out = []
    for p in people:
        s = stats[p.id]
        rate = s["failed"] / s["catch"] if s["catch"] else None
        by_rule = bool(apply_exclusion and rate is not None and rate > study.max_catch_failure_rate)
        admin = p.excluded_by_admin if apply_exclusion else None
        excluded = by_rule if admin is None else bool(admin)
        excluded_by = ("admin" if admin else "catch trials" if excluded else "")
        duration = ((p.finished_at - p.consented_at).total_seconds()
                    if p.finished_at is not None else None)
        out.append({"participant": p.code, "external_id": p.external_id, "answered": s["answered"],
                    "groups": int(groups.get(p.id, 0)),
                    "catch_trials": s["catch"], "catch_failed": s["failed"],
                    "catch_failure_rate": rate, "excluded": excluded, "excluded_by": excluded_by,
                    "excluded_by_admin": p.excluded_by_admin,
                    "finished": p.finished_at is not None,
                    "consented_at": p.consented_at.isoformat(),
                    "finished_at": p.finished_at.isoformat() if p.finished_at else None,
                    "duration_s": duration, "platform_study_id": p.platform_study_id,
                    "platform_session_id": p.platform_session_id,
                    "practice_done": p.practice_done_at is not None,
                    "median_response_ms": statistics.median(s["ms"]) if s["ms"] else None,
                    "left_choice_rate": s["left"] / s["regular"] if s["regular"] else None,
                    "no_webgl": p.no_webgl_at is not None})
    return out


def position_bias(records: Sequence[dict], excluded: set[str]) -> dict[str, Any]:
    """The share of regular choices (after exclusion) on the left, against 50%."""
    kept = [r for r in records if not r["is_catch"] and r["participant"] not in excluded]
    cell = preference(sum(r["chosen_side"] == "left" for r in kept), len(kept)).to_dict()
    return {"left_choices": cell["k"], "n": cell["n"], "left_rate": cell["rate_a"],
            "ci_low": cell["ci_low"], "ci_high": cell["ci_high"], "p_value": cell["p_value"]}


def choices_csv(session: Session, study: Study, apply_exclusion: bool | None = None) -> str:
    records = _choice_records(session, study)
    quality = participant_quality(session, study, records, apply_exclusion)
    excluded = {q["participant"] for q in quality if q["excluded"]}
    lines = []
    for r in records:
        row = dict(r)
        row["chose_a"] = int(r["chose_a"])
        row["is_catch"] = int(r["is_catch"])
        row["excluded"] = int(r["participant"] in excluded)
        row["created_at"] = r["created_at"].isoformat()
        row["response_ms"] = "" if r["response_ms"] is None else r["response_ms"]
        row["first_shown_at"] = r["first_shown_at"].isoformat() if r["first_shown_at"] else ""
        row["response_spans_resume"] = int(r["response_spans_resume"])
        lines.append([row[c] for c in CHOICES_COLUMNS])
    return csv_lines(CHOICES_COLUMNS, lines)


def participants_csv(session: Session, study: Study, apply_exclusion: bool | None = None) -> str:
    """One row per participant: ids, start (consent), finish, total duration, quality."""
    lines = []
    for q in participant_quality(session, study, apply_exclusion=apply_exclusion):
        row = {**q, "started_at": q["consented_at"], "external_id": q["external_id"] or "",
               "platform_study_id": q["platform_study_id"] or "",
               "platform_session_id": q["platform_session_id"] or "",
               "finished_at": q["finished_at"] or "",
               "duration_s": "" if q["duration_s"] is None else round(q["duration_s"], 3),
               "catch_failure_rate": "" if q["catch_failure_rate"] is None else q["catch_failure_rate"],
               "excluded": int(q["excluded"]), "finished": int(q["finished"]),
               "practice_done": int(q["practice_done"]), "no_webgl": int(q["no_webgl"]),
               "median_response_ms": "" if q["median_response_ms"] is None
               else q["median_response_ms"],
               "left_choice_rate": "" if q["left_choice_rate"] is None else q["left_choice_rate"]}
        lines.append([row[c] for c in PARTICIPANTS_COLUMNS])
    return csv_lines(PARTICIPANTS_COLUMNS, lines)


def study_datasets(session: Session, study: Study) -> list[str]:
    found = set(session.scalars(select(Scene.dataset).join(Pair, Pair.scene_id == Scene.id)
                                .where(Pair.study_id == study.id)).all())
    return [d for d in DATASETS if d in found] + sorted(found - set(DATASETS))


_TABLES: ChangeCache[dict[str, Any]] = ChangeCache(size=64)


def fingerprint(session: Session, study: Study, apply_exclusion: bool) -> tuple:
    """What the study's tables are computed from: its choices, participants and pairs (counts,
    last ids and finishing times) and its exclusion rule."""
    choices = session.execute(
        select(func.count(Choice.id), func.max(Choice.id))
        .join(Trial, Choice.trial_id == Trial.id)
        .join(Participant, Trial.participant_id == Participant.id)
        .where(Participant.study_id == study.id)).one()
    people = session.execute(
        select(func.count(Participant.id), func.max(Participant.id),
               func.max(Participant.finished_at))
        .where(Participant.study_id == study.id)).one()
    pairs = session.execute(select(func.count(Pair.id), func.max(Pair.id))
                            .where(Pair.study_id == study.id)).one()
    decided = tuple(session.execute(
        select(Participant.id, Participant.excluded_by_admin)
        .where(Participant.study_id == study.id, Participant.excluded_by_admin.is_not(None))
        .order_by(Participant.id)).all())
    return (tuple(choices), tuple(map(str, people)), tuple(pairs), decided, bool(apply_exclusion),
            study.exclusion_enabled, study.max_catch_failure_rate, study.name)


def table1(session: Session, study: Study, apply_exclusion: bool | None = None) -> dict[str, Any]:
    """The paper's Table 1: per comparison and dataset, the rate of choosing A, n, Wilson 95%
    interval and exact two-sided binomial p-value (H0: 50%), after the exclusion rule; with the
    participants' quality. No bootstrap runs for it (what ``results.csv``, the picture and the
    web app show). Computed once per change of the study's choices."""
    apply_exclusion = study.exclusion_enabled if apply_exclusion is None else apply_exclusion
    return _TABLES.get((study.id, "table1", bool(apply_exclusion)),
                       fingerprint(session, study, apply_exclusion),
                       lambda: _table(session, study, apply_exclusion, full=False))


def results(session: Session, study: Study, apply_exclusion: bool | None = None) -> dict[str, Any]:
    """Table 1 with its participant-bootstrap intervals, the Bradley-Terry scores and the
    agreement per pair (``GET /studies/{id}/results``); computed once per change."""
    apply_exclusion = study.exclusion_enabled if apply_exclusion is None else apply_exclusion
    return _TABLES.get((study.id, "results", bool(apply_exclusion)),
                       fingerprint(session, study, apply_exclusion),
                       lambda: _table(session, study, apply_exclusion, full=True))


def _table(session: Session, study: Study, apply_exclusion: bool, full: bool) -> dict[str, Any]:
    records = _choice_records(session, study)
    quality = participant_quality(session, study, records, apply_exclusion)
    excluded = {q["participant"] for q in quality if q["excluded"]}
    datasets = study_datasets(session, study)
    columns = datasets + ["all"]
    counts: dict[tuple[int, str], list[int]] = defaultdict(lambda: [0, 0])
    by_person: dict[tuple[int, str], dict[int, list[int]]] = defaultdict(
        lambda: defaultdict(lambda: [0, 0]))
    kept = [r for r in records if not r["is_catch"] and r["participant"] not in excluded]
    for r in kept:
        for col in (r["dataset"], "all"):
            c = counts[(r["comparison_id"], col)]
            c[0] += int(r["chose_a"])
            c[1] += 1
            p = by_person[(r["comparison_id"], col)][r["participant_id"]]
            p[0] += int(r["chose_a"])
            p[1] += 1
    table = []
    for comp in study.comparisons:
        cells = {}
        for col in columns:
            cell = preference(*counts.get((comp.id, col), (0, 0))).to_dict()
            if full:
                low, high = participant_bootstrap(
                    [tuple(v) for v in by_person.get((comp.id, col), {}).values()])
                cell["boot_ci_low"] = None if math.isnan(low) else low
                cell["boot_ci_high"] = None if math.isnan(high) else high
            cells[col] = cell
        table.append({"comparison": comp.name, "setting_a": comp.setting_a,
                      "setting_b": comp.setting_b, "cells": cells})
    out = {
        "study": study.id, "name": study.name, "datasets": datasets, "columns": columns,
        "exclusion": {
            "applied": bool(apply_exclusion),
            "rule": ("participants whose catch-trial failure rate is above "
                     f"{study.max_catch_failure_rate:g} are left out"),
            "max_catch_failure_rate": study.max_catch_failure_rate,
            "excluded_participants": sorted(excluded),
        },
        "table": table, "participants": quality,
        "position_bias": position_bias(records, excluded),
    }
    if full:
        out["bootstrap"] = {"resamples": BOOTSTRAP_RESAMPLES, "seed": BOOTSTRAP_SEED,
                            "method": "participants resampled with replacement, pooled rate of "
                                      "A, 2.5% and 97.5% percentiles"}
        out["bradley_terry"] = _bradley_terry(session, study, kept)
        out["agreement"] = _agreement(study, kept)
    return out


def _condition_labels(session: Session, study: Study, records: Sequence[dict]) -> dict[str, str]:
    """Each job's condition: its values of every key any comparison compares."""
    keys = sorted({k for c in study.comparisons for k in c.setting_a})
    ids = {r["job_a"] for r in records} | {r["job_b"] for r in records}
    out = {}
    for job in session.scalars(select(Job).where(Job.id.in_(ids))).all():
        s = comparable_settings(job.settings)
        out[job.id] = setting_label({k: s[k] for k in keys if k in s})
    return out


def _bradley_terry(session: Session, study: Study, records: Sequence[dict]) -> dict[str, Any]:
    """Bradley-Terry scores of the study's conditions over all comparisons, with participant
    bootstrap intervals. A condition is a job's values of all compared keys, so the full
    method shared by several comparisons is one item."""
    labels = _condition_labels(session, study, records)
    items = sorted({labels[r[k]] for r in records for k in ("job_a", "job_b") if r[k] in labels})
    index = {name: i for i, name in enumerate(items)}
    per_person: dict[int, list[tuple[int, int]]] = defaultdict(list)
    tally = {name: [0, 0] for name in items}
    for r in records:
        a, b = labels.get(r["job_a"]), labels.get(r["job_b"])
        if a is None or b is None:
            continue
        win, lose = (a, b) if r["chose_a"] else (b, a)
        per_person[r["participant_id"]].append((index[win], index[lose]))
        tally[win][0] += 1
        tally[win][1] += 1
        tally[lose][1] += 1
    score, low, high = bradley_terry_bootstrap(len(items), list(per_person.values()))

    def clean(x):
        return None if math.isnan(float(x)) else float(x)
    return {
        "method": "choix.ilsr_pairwise (alpha 0.01), log-strengths with mean 0; 95% interval "
                  f"from {200} participant resamples (seed {BOOTSTRAP_SEED})",
        "items": [{"setting": name, "score": clean(score[i]), "ci_low": clean(low[i]),
                   "ci_high": clean(high[i]), "wins": tally[name][0], "judged": tally[name][1]}
                  for i, name in enumerate(items)],
    }


def _agreement(study: Study, records: Sequence[dict]) -> dict[str, Any]:
    """Per pair: the share of its judgements agreeing with the pair's majority; per comparison
    the mean over its pairs with at least two judgements."""
    per_pair: dict[int, list[int]] = defaultdict(lambda: [0, 0])
    comp_of = {}
    for r in records:
        c = per_pair[r["pair"]]
        c[0] += int(r["chose_a"])
        c[1] += 1
        comp_of[r["pair"]] = r["comparison"]
    pairs = [{"pair": pid, "comparison": comp_of[pid], "n": n, "chose_a": k,
              "majority_share": majority_share(k, n)} for pid, (k, n) in sorted(per_pair.items())]
    by_comp = {}
    for comp in study.comparisons:
        shares = [p["majority_share"] for p in pairs if p["comparison"] == comp.name and p["n"] >= 2]
        by_comp[comp.name] = {"pairs": len(shares),
                              "mean_majority_share": sum(shares) / len(shares) if shares else None}
    return {"pairs": pairs, "comparisons": by_comp}


RESULT_FIELDS = ("rate_a", "n", "k", "ci_low", "ci_high", "p_value")


def results_csv(res: dict[str, Any]) -> str:
    """Table 1 (``table1``'s or ``results``' answer) as CSV: one row per comparison."""
    header = ["comparison", "setting_a", "setting_b"]
    for col in res["columns"]:
        header += [f"{col}_{f}" for f in RESULT_FIELDS]
    lines = []
    for row in res["table"]:
        line = [row["comparison"], setting_label(row["setting_a"]), setting_label(row["setting_b"])]
        for col in res["columns"]:
            line += [row["cells"][col][f] for f in RESULT_FIELDS]
        lines.append(line)
    return csv_lines(header, lines)


def results_png(res: dict[str, Any]) -> bytes:
    """Table 1 drawn by ``lasst.experiments.plots.plot_results`` (one bar per comparison and
    dataset, where someone chose)."""
    import tempfile
    from pathlib import Path

    from lasst.experiments.plots import plot_results

    rows = [{"comparison": row["comparison"], "dataset": col, **row["cells"][col]}
            for row in res["table"] for col in res["columns"]]
    with tempfile.TemporaryDirectory(prefix="lasst-results-") as d:
        path = Path(d) / "results.png"
        plot_results(rows, path, title=f"{res['name']}: preference for A (95% interval)")
        return path.read_bytes()
