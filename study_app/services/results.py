"""The study's results: every choice as a record, participants' catch-trial quality, the paper's
Table 1 and the CSV exports."""
from __future__ import annotations

import csv
import io
from collections import defaultdict
from typing import Any, Sequence

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.models import DATASETS, Scene
from study_app.models import Choice, Comparison, Group, Pair, Participant, Study, Trial
from study_app.services.pairs import setting_label
from study_app.stats import preference

CHOICES_COLUMNS = [
    # What each choice compared and chose, in this order ...
    "participant", "group", "trial", "comparison", "scene", "dataset", "prompt",
    "left_setting", "right_setting", "chosen_setting", "chose_a", "response_ms", "created_at",
    # ... then bookkeeping that makes the file self-contained.
    "external_id", "is_catch", "chosen_side", "excluded", "pair", "left_job", "right_job",
]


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
    return [d for d in DATASETS if d in found] + sorted(found - set(DATASETS))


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
