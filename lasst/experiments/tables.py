"""Table 2 and the per-job `runs` table, computed from each job's `report.json`.

Units. A job's CLIP score is the mean over its categories (a job styles one room with one prompt
set); Table 2's score cells are the mean and sample standard deviation (n - 1) over jobs. Its time
cells are per category: the mean and standard deviation over every category of every job. A
standard deviation of fewer than two values is empty, never 0. Every row lists the ids of the jobs
it was computed from, and `runs` has one row per job and category, so every number can be traced
back to a job.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..atomic import atomic_open, write_json
from ..report import RunReport
from ..settings import StylizeSettings
from .csvfile import csv_text
from .spec import DATASETS, PlannedJob, SkippedJobs

ALL = "all"
# The paper's Table 2 reads regulariser (none, rgb, hsv) x sampling (lasst, text2mesh); mask
# variants follow. Values not listed here sort after, in the experiment's variant order.
_ROW_ORDER = {
    "mask": ("gt", "predicted", "none"),
    "regularization": ("none", "rgb", "hsv"),
    "sampling": ("lasst", "text2mesh"),
}


@dataclass(frozen=True)
class CategoryScores:
    """The numbers Table 2 needs from one category of one report.

    clip_score_eval_from: the report key the evaluation score was read from (`clip_score_eval`,
    or `clip_score` for a report written before lasst recorded both scores); clip_score_train
    is None when the report has no such score.
    """

    name: str
    id: int
    prompt: str
    clip_score_eval: float
    clip_score_train: float | None
    clip_score_eval_from: str
    optimize_seconds: float
    preprocess_seconds: float


def _score(typed: Any, raw: Mapping[str, Any], key: str) -> float | None:
    """Score `key` of a category: the typed report's field, or, for a report written by a newer
    lasst than the typed reader knows, the raw JSON's number; None when neither has it."""
    value = getattr(typed, key, None)
    if value is None:
        value = raw.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"report category '{typed.name}': '{key}' must be a number; got "
                         f"{value!r}")
    return float(value)


def read_report_scores(report: Mapping[str, Any] | RunReport | str
                       ) -> tuple[list[CategoryScores], str]:
    """(per-category scores, device) of one report (its dict, JSON text or `RunReport`),
    read through `lasst.report.RunReport`: the one place report fields are read here.

    Falls back to `clip_score` for the evaluation score (and leaves the training score empty)
    only for reports that predate `clip_score_eval`/`clip_score_train`.
    """
    if isinstance(report, RunReport):
        typed, raw = report, report.to_json()
    else:
        if isinstance(report, str):
            report = json.loads(report)
        typed = RunReport.from_json(report)
        raw = report
    if not typed.categories:
        raise ValueError("the report has no categories")
    raw_cats = raw.get("categories") or []
    out = []
    for i, cat in enumerate(typed.categories):
        raw_cat = raw_cats[i] if i < len(raw_cats) and isinstance(raw_cats[i], Mapping) else {}
        evaluated = _score(cat, raw_cat, "clip_score_eval")
        source = "clip_score_eval"
        if evaluated is None:
            evaluated, source = float(cat.clip_score), "clip_score"
        out.append(CategoryScores(
            name=cat.name, id=cat.id, prompt=cat.prompt, clip_score_eval=evaluated,
            clip_score_train=_score(cat, raw_cat, "clip_score_train"),
            clip_score_eval_from=source, optimize_seconds=float(cat.optimize_seconds),
            preprocess_seconds=float(cat.preprocess_seconds)))
    return out, typed.device


@dataclass(frozen=True)
class JobRecord:
    """A finished job with the numbers of its report."""

    job_id: str
    experiment: str
    run: int
    scene: str
    dataset: str
    variant: str
    variant_index: int
    seed: int
    sampling: str
    mask: str
    regularization: str
    device: str
    categories: tuple[CategoryScores, ...]

    @property
    def clip_score_eval(self) -> float:
        return statistics.fmean(c.clip_score_eval for c in self.categories)

    @property
    def clip_score_train(self) -> float | None:
        train = [c.clip_score_train for c in self.categories]
        return None if any(t is None for t in train) else statistics.fmean(train)


def job_record(job: PlannedJob, job_id: str, report: Mapping[str, Any],
               experiment: str) -> JobRecord:
    """The record of planned `job`, finished as `job_id` with `report` (its report.json)."""
    cats, device = read_report_scores(report)
    s: StylizeSettings = job.settings
    return JobRecord(job_id=str(job_id), experiment=experiment, run=job.run,
                     scene=job.scene.label, dataset=job.scene.dataset, variant=job.variant,
                     variant_index=job.variant_index, seed=job.seed, sampling=s.sampling,
                     mask=s.mask, regularization=s.regularization, device=device,
                     categories=tuple(cats))


def _mean(values: Sequence[float]) -> float | None:
    return statistics.fmean(values) if values else None


def _sd(values: Sequence[float]) -> float | None:
    return statistics.stdev(values) if len(values) >= 2 else None


def _rank(name: str, value: str) -> int:
    order = _ROW_ORDER[name]
    return order.index(value) if value in order else len(order)


TABLE2_FIELDS = ("variant", "regularization", "sampling", "mask", "dataset", "n_runs",
                 "n_categories", "clip_score_eval_mean", "clip_score_eval_sd",
                 "clip_score_train_mean", "optimize_seconds_mean", "optimize_seconds_sd",
                 "preprocess_seconds_mean", "device", "clip_score_eval_from", "job_ids")


def table2(records: Iterable[JobRecord]) -> list[dict[str, Any]]:
    """Table 2: one row per variant and dataset (scannet, scenenn, other where present, then
    all), variants in the paper's layout (regulariser x sampling, then mask rows)."""
    records = list(records)
    by_variant: dict[str, list[JobRecord]] = {}
    for r in records:
        by_variant.setdefault(r.variant, []).append(r)

    def order(name: str) -> tuple:
        r = by_variant[name][0]
        return (_rank("mask", r.mask), _rank("regularization", r.regularization),
                _rank("sampling", r.sampling), r.variant_index)

    rows = []
    for name in sorted(by_variant, key=order):
        group = by_variant[name]
        first = group[0]
        for dataset in [d for d in DATASETS if any(r.dataset == d for r in group)] + [ALL]:
            sel = sorted((r for r in group if dataset == ALL or r.dataset == dataset),
                         key=lambda r: (r.run, r.seed, r.job_id))
            cats = [c for r in sel for c in r.categories]
            train = [r.clip_score_train for r in sel]
            evals = [r.clip_score_eval for r in sel]
            opt = [c.optimize_seconds for c in cats]
            rows.append({
                "variant": name, "regularization": first.regularization,
                "sampling": first.sampling, "mask": first.mask, "dataset": dataset,
                "n_runs": len(sel), "n_categories": len(cats),
                "clip_score_eval_mean": _mean(evals), "clip_score_eval_sd": _sd(evals),
                "clip_score_train_mean": None if any(t is None for t in train) else _mean(train),
                "optimize_seconds_mean": _mean(opt), "optimize_seconds_sd": _sd(opt),
                "preprocess_seconds_mean": _mean([c.preprocess_seconds for c in cats]),
                "device": ", ".join(sorted({r.device for r in sel})),
                "clip_score_eval_from": ", ".join(sorted({c.clip_score_eval_from for c in cats})),
                "job_ids": [r.job_id for r in sel],
            })
    return rows


def seed_spread(records: Iterable[JobRecord]) -> list[dict[str, Any]]:
    """Each variant's spread over seeds: its CLIP score at each seed (the mean over that seed's
    jobs, one per run), and the mean, sample standard deviation (n - 1; None below two seeds),
    lowest and highest of those per-seed scores. Variants in Table 2's order."""
    records = list(records)
    order = [row["variant"] for row in table2(records) if row["dataset"] == ALL]
    out = []
    for name in order:
        mine = [r for r in records if r.variant == name]
        seeds = sorted({r.seed for r in mine})
        per_seed = {s: statistics.fmean(r.clip_score_eval for r in mine if r.seed == s)
                    for s in seeds}
        values = list(per_seed.values())
        out.append({"variant": name, "n_seeds": len(seeds), "per_seed": per_seed,
                    "mean": _mean(values), "sd": _sd(values),
                    "min": min(values), "max": max(values)})
    return out


RUNS_FIELDS = ("experiment", "job_id", "run", "scene", "dataset", "variant", "seed", "sampling",
               "mask", "regularization", "category", "category_id", "prompt", "clip_score_eval",
               "clip_score_train", "clip_score_eval_from", "optimize_seconds",
               "preprocess_seconds", "device")


def runs_rows(records: Iterable[JobRecord]) -> list[dict[str, Any]]:
    """One row per job and category, in run, variant, seed order."""
    rows = []
    for r in sorted(records, key=lambda r: (r.run, r.variant_index, r.seed, r.job_id)):
        for c in r.categories:
            rows.append({
                "experiment": r.experiment, "job_id": r.job_id, "run": r.run, "scene": r.scene,
                "dataset": r.dataset, "variant": r.variant, "seed": r.seed,
                "sampling": r.sampling, "mask": r.mask, "regularization": r.regularization,
                "category": c.name, "category_id": c.id, "prompt": c.prompt,
                "clip_score_eval": c.clip_score_eval, "clip_score_train": c.clip_score_train,
                "clip_score_eval_from": c.clip_score_eval_from,
                "optimize_seconds": c.optimize_seconds,
                "preprocess_seconds": c.preprocess_seconds, "device": r.device,
            })
    return rows


# --- writers -----------------------------------------------------------------------------------

def write_csv(path: str | Path, rows: Iterable[Mapping[str, Any]], fields: Sequence[str]) -> None:
    """``csv_text`` (the one writer, with its formula guard) written atomically to ``path``."""
    with atomic_open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(csv_text(rows, fields))


def table2_json(experiment: str, rows: list[dict[str, Any]],
                skipped: Iterable[SkippedJobs] = (),
                failures: Iterable[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """table2.json's content: the rows, which run x variant were skipped and which jobs failed."""
    return {"experiment": experiment, "fields": list(TABLE2_FIELDS), "rows": rows,
            "skipped": [s.to_dict() for s in skipped], "failures": list(failures)}


def write_tables(directory: str | Path, experiment: str, records: Sequence[JobRecord],
                 skipped: Iterable[SkippedJobs] = (),
                 failures: Iterable[Mapping[str, Any]] = ()) -> list[dict[str, Any]]:
    """Write table2.csv, table2.json and runs.csv into `directory` (each all or nothing);
    returns Table 2's rows."""
    d = Path(directory)
    rows = table2(records)
    write_csv(d / "table2.csv", rows, TABLE2_FIELDS)
    write_json(d / "table2.json", table2_json(experiment, rows, skipped, failures))
    write_csv(d / "runs.csv", runs_rows(records), RUNS_FIELDS)
    return rows
