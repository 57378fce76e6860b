"""An experiment's tables (Table 2, the per-job records, ``table2.json``), computed once per
change of its jobs and served from that by every route and page.

What the tables depend on is the experiment's stored request and its jobs: which job holds each
cell, its status and when it finished. That fingerprint is one query; only when it changes are
the plan expanded again and the succeeded jobs' reports read again (``ChangeCache``).
"""
from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from lasst.experiments import (JobRecord, RUNS_FIELDS, TABLE2_FIELDS, csv_text, job_record,
                               runs_rows, table2, table2_json)
from lasst.report import REPORT_FILE

from server.core.errors import Conflict
from server.core.memo import ChangeCache
from server.core.models import Experiment, ExperimentJob, Job
from server.core.storage import Storage
from server.experiments.cells import cells
from server.experiments.service import first_line

__all__ = ["Tables", "runs_csv", "table2_csv", "table2_png", "tables"]


@dataclass(frozen=True)
class Tables:
    """Table 2's rows, the records of the succeeded jobs and ``table2.json``'s body."""

    rows: list[dict[str, Any]]
    records: list[JobRecord]
    body: dict[str, Any]


_CACHE: ChangeCache[Tables] = ChangeCache(size=32)


def fingerprint(session: Session, experiment: Experiment) -> str:
    """What the tables are computed from: the request, and each cell's job, status and finish."""
    rows = session.execute(
        select(ExperimentJob.run, ExperimentJob.variant, ExperimentJob.seed, Job.id, Job.status,
               Job.finished_at, Job.result_dir)
        .join(Job, ExperimentJob.job_id == Job.id)
        .where(ExperimentJob.experiment_id == experiment.id)
        .order_by(ExperimentJob.run, ExperimentJob.variant, ExperimentJob.seed)).all()
    payload = json.dumps([experiment.name, experiment.spec, [list(map(str, r)) for r in rows]],
                         sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()


def _compute(session: Session, storage: Storage, experiment: Experiment) -> Tables:
    _, the_plan, found = cells(session, experiment)
    records: list[JobRecord] = []
    failures = []
    for c in found:
        where = {"job_id": c.job.id, "run": c.planned.run, "variant": c.planned.variant,
                 "seed": c.planned.seed}
        if c.job.status == "failed":
            failures.append({**where, "reason": first_line(c.job.error)})
        if c.job.status != "succeeded":
            continue
        key = storage.result_key(c.job.result_dir, REPORT_FILE)
        try:
            if key is None:
                raise ValueError("the job has no result directory")
            with storage.open(key) as fh:
                report = json.load(fh)
            records.append(job_record(c.planned, c.job.id, report, experiment.name))
        except (OSError, TypeError, ValueError) as exc:
            failures.append({**where, "reason": f"its report cannot be read: {exc}"})
    rows = table2(records)
    return Tables(rows, records, table2_json(experiment.name, rows, the_plan.skipped, failures))


def tables(session: Session, storage: Storage, experiment: Experiment) -> Tables:
    """The experiment's tables from its succeeded jobs' own reports, computed again only when
    one of its jobs changed."""
    return _CACHE.get(experiment.id, fingerprint(session, experiment),
                      lambda: _compute(session, storage, experiment))


def table2_csv(rows: list[dict[str, Any]]) -> str:
    return csv_text(rows, TABLE2_FIELDS)


def runs_csv(records: list[JobRecord]) -> str:
    return csv_text(runs_rows(records), RUNS_FIELDS)


def table2_png(rows: list[dict[str, Any]], name: str) -> bytes:
    from lasst.experiments.plots import plot_table2

    if not rows:
        raise Conflict("no job of this experiment has succeeded yet; Table 2 has no row to draw")
    with tempfile.TemporaryDirectory(prefix="lasst-table2-") as d:
        path = Path(d) / "table2.png"
        plot_table2(rows, path, title=f"{name}: CLIP score per variant")
        return path.read_bytes()
