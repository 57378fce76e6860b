"""How long an experiment would run, before it is created (and, once it runs, how long it has
left, ``time_left``): per variant, from the service's one
run-time estimator (``server.jobs.estimate``: per-job fixed cost, view search per category,
per-iteration rate, measured here by mask mode, device and room size), and when it would start
behind the jobs already queued or running.

The total assumes the jobs run one after another (one worker); jobs an equal finished job would
answer (reused) are counted too, so the estimate errs long.
"""
from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from lasst.experiments import ExperimentSpec, plan

from server.core.errors import Invalid
from server.core.models import Scene
from server.experiments.cells import scene_refs
from server.jobs.estimate import (Outlook, duration_words, job_estimate, measured_runs,
                                  mode_of)

__all__ = ["estimate_experiment", "time_left"]


def estimate_experiment(session: Session, body: dict[str, Any], max_jobs: int,
                        queue_s: float = 0.0) -> dict[str, Any]:
    """The run time of the experiment ``body`` (``POST /experiments``'s shape) would have, per
    variant and in all, and ``queue_s``, the wait behind the jobs ahead; ``Invalid`` with the
    experiment's own sentence when it cannot be planned."""
    runs = body.get("runs") or []
    refs = scene_refs(session, {r.get("scene_id") for r in runs if isinstance(r, dict)})
    try:
        the_plan = plan(ExperimentSpec.from_dict(body, refs), max_jobs)
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    vertices = dict(session.execute(select(Scene.id, Scene.num_vertices)
                                    .where(Scene.id.in_(list(refs)))).all())
    rates = measured_runs(session)
    per_variant: dict[str, dict[str, Any]] = {}
    for job in the_plan.jobs:
        mode = mode_of(job.settings.mask)
        est = job_estimate(rates, job.settings.to_dict(),
                           int(vertices.get(job.scene.id) or 0), len(job.prompts))
        v = per_variant.setdefault(job.variant, {"variant": job.variant, "jobs": 0,
                                                 "iterations": 0, "seconds": 0.0,
                                                 "mode": mode, "sources": set(),
                                                 "basis": est.basis})
        v["jobs"] += 1
        v["iterations"] += est.iterations
        v["seconds"] += est.seconds
        v["sources"].add(est.source)
    variants = []
    for v in per_variant.values():
        sources = v.pop("sources")
        v["source"] = "measured" if sources == {"measured"} else "default"
        v["seconds_per_iteration"] = v["seconds"] / v["iterations"] if v["iterations"] else None
        v["seconds"] = round(v["seconds"], 3)
        variants.append(v)
    return {"jobs": len(the_plan.jobs), "seconds": round(sum(v["seconds"] for v in variants), 3),
            "queue_s": round(queue_s, 1),
            "variants": variants, "skipped": [s.to_dict() for s in the_plan.skipped],
            "measured_jobs": len(rates)}


def time_left(jobs: dict[str, str], outlook: Outlook) -> tuple[float | None, str]:
    """(seconds, basis) until the last of an experiment's unfinished jobs ends: ``jobs`` maps
    each of its job ids to its status, ``outlook`` is the service's queue
    (``server.jobs.service.queue_outlook``), so the estimate is the one the job pages and the
    queue show. (None, "") when no job of it is queued or running."""
    running = sorted(j for j, s in jobs.items() if s == "running")
    queued = sorted(j for j, s in jobs.items() if s == "queued")
    ends = [outlook.ends_in_s[j] for j in running + queued if j in outlook.ends_in_s]
    if not ends:
        return None, ""
    parts = []
    if running:
        parts.append(f"{len(running)} running, each with the time left its worker's clock gives")
    if queued:
        forecasts = [outlook.forecasts[j] for j in queued if j in outlook.forecasts]
        if forecasts:
            last = max(forecasts, key=lambda f: f.position)
            first = min(forecasts, key=lambda f: f.position)
            parts.append(
                f"{len(queued)} queued, the first with {first.ahead} job"
                f"{'' if first.ahead == 1 else 's'} ahead of it, the last starting in about "
                f"{duration_words(last.start_in_s)} on {outlook.workers} worker"
                f"{'' if outlook.workers == 1 else 's'} and running about "
                f"{duration_words(last.estimate.seconds)} ({last.estimate.basis})")
    return max(ends), "Until the last of its jobs ends: " + "; ".join(parts)
