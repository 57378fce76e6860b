"""The experiments domain's service: a request becomes an experiment of jobs; its status, its
tables.

The expansion (runs x variants x seeds, what is skipped, the content key) and the tables are
``lasst.experiments``'s, the same functions ``lasst experiment run`` calls. Jobs are created,
sent and cancelled through ``server.jobs.lifecycle``.
"""
from __future__ import annotations

import hashlib
import json
from collections import Counter
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from lasst.experiments import ExperimentSpec, PlannedJob, content_key, plan
from lasst.report import REPORT_FILE
from lasst.settings import StylizeSettings

from server.core.db import utcnow
from server.core.errors import Conflict, Invalid
from server.core.models import JOB_STATUSES, TERMINAL_STATUSES, Experiment, ExperimentJob, Job
from server.core.rows import by_idempotency_key, check_offset, commit_or_existing
from server.core.settings import Settings
from server.core.storage import Storage
from server.experiments.cells import Cell, cells, get_experiment, scene_refs
from server.experiments.estimate import time_left
from server.experiments.schemas import ExperimentCreate
from server.jobs import lifecycle
from server.jobs.estimate import Outlook
from server.jobs.job_settings import check_prompts_fit

__all__ = ["cancel_experiment", "create_experiment", "experiment_view",
           "get_experiment", "list_experiments"]


def _request_hash(body: ExperimentCreate) -> str:
    payload = json.dumps(body.spec_body(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()


def _job_prompts(job: PlannedJob) -> dict[str, str]:
    """``{NYU40 name: prompt}`` as the jobs domain stores them, checked by lasst's one prompt
    validation against the labels the job runs on."""
    from lasst.prompts import PromptError, resolve_prompts

    ref = job.scene
    predicted = job.settings.mask == "predicted"
    present = ref.predicted_categories if predicted else ref.categories
    try:
        specs = resolve_prompts(dict(job.prompts), {i: 1 for i in (present or ())})
    except PromptError as exc:
        where = "with its predicted labels" if predicted else ""
        raise Invalid(f"run {job.run} on scene '{ref.label}'{' ' + where if where else ''}: "
                      f"{exc}") from None
    return {s.category.name: s.label for s in specs}


def _reusable_jobs(session: Session, storage: Storage, scene_ids: set[str],
                   clip_model: str) -> dict[str, Job]:
    """content key -> the latest succeeded job with that key, this CLIP model and a report."""
    found: dict[str, Job] = {}
    rows = session.scalars(
        select(Job).where(Job.status == "succeeded", Job.scene_id.in_(scene_ids),
                          Job.clip_model == clip_model)
        .order_by(Job.finished_at, Job.id)).all()
    for job in rows:
        try:
            key = content_key(job.scene_id, list(job.prompts.items()),
                              StylizeSettings.from_dict(dict(job.settings)))
        except ValueError:
            continue
        report = storage.result_key(job.result_dir, REPORT_FILE)
        if report is not None and storage.exists(report):
            found[key] = job
    return found


def create_experiment(session: Session, settings: Settings, body: ExperimentCreate,
                      idempotency_key: str | None = None) -> tuple[Experiment, bool]:
    """Validate, expand and insert the experiment and its jobs, then send the new jobs; returns
    (experiment, created). Any refusal (422) or a broker that takes no job (503) leaves nothing."""
    if idempotency_key is not None:
        idempotency_key = idempotency_key.strip()
        if not idempotency_key or len(idempotency_key) > 255:
            raise Invalid("Idempotency-Key must be 1 to 255 characters")
    req_hash = _request_hash(body)
    if idempotency_key:
        existing = by_idempotency_key(session, Experiment, idempotency_key, req_hash)
        if existing is not None:
            return existing, False

    refs = scene_refs(session, {r.scene_id for r in body.runs})
    try:
        spec = ExperimentSpec.from_dict(body.spec_body(), refs)
        the_plan = plan(spec, settings.max_experiment_jobs)
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    iterations = the_plan.jobs[0].settings.iterations
    if iterations > settings.max_iterations:
        raise Invalid(f"iterations must be at most {settings.max_iterations} on this server; "
                      f"got {iterations}")
    prompts = {(j.run, j.settings.mask == "predicted"): _job_prompts(j) for j in the_plan.jobs}
    for j in the_plan.jobs:
        check_prompts_fit(prompts[(j.run, j.settings.mask == "predicted")].items(), j.settings,
                          settings.clip_model, where=f"run {j.run} on scene '{j.scene.label}': ")

    reusable = _reusable_jobs(session, settings.storage, {r.scene.id for r in spec.runs},
                              settings.clip_model)
    experiment = Experiment(name=spec.name, spec=spec.to_dict(),
                            skipped=[s.to_dict() for s in the_plan.skipped],
                            clip_model=settings.clip_model, idempotency_key=idempotency_key or None,
                            request_hash=req_hash, cancel_requested=False, created_at=utcnow())
    session.add(experiment)
    new_ids: list[str] = []
    made: dict[str, str] = {}           # content key -> job id created for this experiment
    for job in the_plan.jobs:
        key = job.content_key
        old = reusable.get(key)
        if old is not None:
            job_id, reused = old.id, True
        elif key in made:
            job_id, reused = made[key], False
        else:
            job_settings = job.settings.to_dict()
            row = lifecycle.new_job(
                scene_id=job.scene.id, prompts=prompts[(job.run, job.settings.mask == "predicted")],
                forbidden=list(job_settings["forbidden"]), settings=job_settings,
                clip_model=settings.clip_model, iterations=job.settings.iterations,
                category_count=len(job.prompts))
            session.add(row)
            job_id, reused = row.id, False
            made[key] = job_id
            new_ids.append(job_id)
        experiment.jobs.append(ExperimentJob(
            job_id=job_id, run=job.run, variant=job.variant, variant_index=job.variant_index,
            seed=job.seed, content_key=key, reused=reused))
    existing = commit_or_existing(session, Experiment, idempotency_key, req_hash)
    if existing is not None:
        return existing, False
    experiment_id = experiment.id

    def release(s: Session) -> None:
        s.execute(delete(ExperimentJob).where(ExperimentJob.experiment_id == experiment_id))
        s.execute(delete(Experiment).where(Experiment.id == experiment_id))

    if new_ids:
        lifecycle.enqueue_new_batch(session, new_ids, release)
    return experiment, True


def list_experiments(session: Session, limit: int, offset: int) -> tuple[list[Experiment], int]:
    check_offset(offset)
    rows = list(session.scalars(select(Experiment).order_by(Experiment.created_at.desc(),
                                                            Experiment.id)
                                .limit(limit).offset(offset)))
    total = session.scalar(select(func.count()).select_from(Experiment)) or 0
    return rows, total


# --- status ------------------------------------------------------------------------------------
def _total_iterations(cell: Cell) -> int:
    return cell.planned.settings.iterations * len(cell.planned.prompts)


def _done_iterations(cell: Cell) -> int:
    job = cell.job
    total = _total_iterations(cell)
    if job.status == "succeeded":
        return total
    if job.status == "running" and job.category_index and job.iteration is not None:
        per = cell.planned.settings.iterations
        return min(total, (job.category_index - 1) * per + job.iteration)
    return 0


def _status(counts: Counter) -> str:
    n = sum(counts.values())
    if counts["queued"] + counts["running"]:
        return "queued" if counts["queued"] == n else "running"
    if counts["succeeded"] == n:
        return "succeeded"
    return "cancelled" if counts["cancelled"] else "failed"


def first_line(text: str | None) -> str:
    lines = (text or "").strip().splitlines()
    return lines[0] if lines else "failed without a message"


def experiment_view(session: Session, experiment: Experiment,
                    outlook: Outlook | None = None) -> dict[str, Any]:
    """``ExperimentPublic``'s fields: counts, per-variant progress, failures, cells, and the time
    left from the service's one estimator, given its queue ``outlook``
    (``server.jobs.service.queue_outlook``; without one the time left is null)."""
    spec, the_plan, found = cells(session, experiment)
    now = utcnow()
    counts: Counter = Counter({s: 0 for s in JOB_STATUSES})
    for c in found:
        counts[c.job.status] += 1
    variants = []
    for v in spec.variants:
        mine = [c for c in found if c.planned.variant == v.name]
        if not mine:
            continue
        vc: Counter = Counter({s: 0 for s in JOB_STATUSES})
        for c in mine:
            vc[c.job.status] += 1
        done = sum(_done_iterations(c) for c in mine)
        total = sum(_total_iterations(c) for c in mine)
        variants.append({"variant": v.name, "jobs": len(mine), "counts": dict(vc),
                         "iterations_done": done, "iterations_total": total,
                         "progress": done / total if total else 1.0})
    # The rate: wall seconds per iteration of this experiment's own (not reused) jobs, from
    # their start, so loading and preprocessing count too.
    seconds = iterations = 0.0
    for c in {c.job.id: c for c in found if not c.reused}.values():
        job = c.job
        if job.started_at is None:
            continue
        if job.status == "succeeded" and job.finished_at is not None:
            seconds += (job.finished_at - job.started_at).total_seconds()
            iterations += _total_iterations(c)
        elif job.status == "running" and _done_iterations(c) > 0:
            seconds += (now - job.started_at).total_seconds()
            iterations += _done_iterations(c)
    unique = {c.job.id: c for c in found}.values()
    remaining = sum(_total_iterations(c) - _done_iterations(c) for c in unique
                    if c.job.status in ("queued", "running"))
    per_iteration = seconds / iterations if iterations else None
    eta, basis = None, ""
    if outlook is not None:
        eta, basis = time_left({c.job.id: c.job.status for c in unique}, outlook)
        eta = 0.0 if eta is None else round(eta, 1)  # nothing left to run
    base = f"/experiments/{experiment.id}"
    return {
        "id": experiment.id, "name": experiment.name, "status": _status(counts),
        "created_at": experiment.created_at, "clip_model": experiment.clip_model,
        "cancel_requested": experiment.cancel_requested, "jobs": len(found),
        "reused": sum(1 for c in found if c.reused), "counts": dict(counts),
        "variants": variants, "remaining_iterations": int(remaining),
        "seconds_per_iteration": per_iteration, "eta_seconds": eta, "eta_basis": basis or None,
        "failures": [{"job_id": c.job.id, "run": c.planned.run, "variant": c.planned.variant,
                      "seed": c.planned.seed, "reason": first_line(c.job.error)}
                     for c in found if c.job.status == "failed"],
        "skipped": [s.to_dict() for s in the_plan.skipped],
        "study_id": experiment.study_id, "spec": experiment.spec,
        "cells": [{"run": c.planned.run, "variant": c.planned.variant, "seed": c.planned.seed,
                   "scene_id": c.planned.scene.id, "job_id": c.job.id, "status": c.job.status,
                   "reused": c.reused} for c in found],
        "links": {name: f"{base}/{name}" for name in
                  ("table2.csv", "table2.json", "table2.png", "runs.csv", "study")},
    }


def cancel_experiment(session: Session, experiment: Experiment) -> Experiment:
    """Cancel every queued job of the experiment and stop its running ones (through the
    lifecycle); finished jobs, reused ones included, stay as they are."""
    experiment.cancel_requested = True
    session.commit()
    _, _, found = cells(session, experiment)
    for job_id in sorted({c.job.id for c in found if c.job.status not in TERMINAL_STATUSES}):
        try:
            lifecycle.request_cancel(session, job_id)
        except Conflict:
            pass    # it finished meanwhile
    return experiment
