"""How long an experiment would run, before it is created: per variant, from the rates of jobs
that finished on this service.

A job's rate is its wall time from start to finish (loading, view search and export included)
over its iterations (per category x categories). The whole-room ``mask=none`` run renders every
vertex at every iteration and is much slower per iteration than a masked one, so rates are kept
apart by mask mode (``gt`` and ``predicted`` both render one category at a time and share
theirs) and, among a mode's jobs, the ones on the scene with the nearest vertex count are used
(the median of the ``NEAREST`` nearest, as one slow or fast run should not decide). Where this
service has no finished job of a mode, ``DEFAULT_SECONDS_PER_ITERATION`` answers: a fixed part
(rendering the views, CLIP's forward and backward pass) plus a part growing with the scene's
vertex count, per ``DEFAULT_RATE_VERTICES`` vertices (CPU figures of this project's runs; the
form says "default" beside them).

The total assumes the jobs run one after another (one worker); jobs an equal finished job would
answer (reused) are counted too, so the estimate errs long.
"""
from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from lasst.experiments import ExperimentSpec, plan

from server.core.errors import Invalid
from server.core.models import Job, Scene
from server.experiments.cells import scene_refs

__all__ = ["DEFAULT_SECONDS_PER_ITERATION", "Rate", "estimate_experiment", "measured_rates"]

#: Seconds per iteration when no finished job of the mode is known: (fixed, per
#: ``DEFAULT_RATE_VERTICES`` vertices), at the default image size on a CPU.
DEFAULT_SECONDS_PER_ITERATION = {"masked": (0.5, 0.7), "none": (1.0, 2.5)}
DEFAULT_RATE_VERTICES = 50_000
#: How many of the nearest measured jobs (by vertex count) a rate is the median of.
NEAREST = 5
#: How many of the latest finished jobs are read for rates.
RECENT_JOBS = 500


def mode_of(mask: str) -> str:
    """The rate class of a mask setting: the whole room (``none``) or one category at a time."""
    return "none" if mask == "none" else "masked"


@dataclass(frozen=True)
class Rate:
    """A measured job: its mode, its scene's vertex count and its seconds per iteration."""

    mode: str
    vertices: int
    seconds_per_iteration: float


def measured_rates(session: Session) -> list[Rate]:
    """The rates of this service's latest succeeded jobs (those with a start and a finish)."""
    rows = session.execute(
        select(Job.settings, Job.iterations, Job.category_count, Job.started_at, Job.finished_at,
               Scene.num_vertices)
        .join(Scene, Scene.id == Job.scene_id)
        .where(Job.status == "succeeded", Job.started_at.is_not(None),
               Job.finished_at.is_not(None))
        .order_by(Job.finished_at.desc()).limit(RECENT_JOBS)).all()
    out = []
    for settings, iterations, categories, started, finished, vertices in rows:
        n = (iterations or 0) * (categories or 0)
        seconds = (finished - started).total_seconds()
        if n <= 0 or seconds <= 0 or not vertices:
            continue
        out.append(Rate(mode_of(str((settings or {}).get("mask", "gt"))), int(vertices),
                        seconds / n))
    return out


def rate_for(rates: list[Rate], mode: str, vertices: int) -> tuple[float, str]:
    """(seconds per iteration, where it comes from: ``measured`` or ``default``)."""
    mine = [r for r in rates if r.mode == mode]
    if mine:
        mine.sort(key=lambda r: abs(math.log(max(r.vertices, 1) / max(vertices, 1))))
        return statistics.median(r.seconds_per_iteration for r in mine[:NEAREST]), "measured"
    fixed, per_size = DEFAULT_SECONDS_PER_ITERATION[mode]
    return fixed + per_size * max(vertices, 0) / DEFAULT_RATE_VERTICES, "default"


def estimate_experiment(session: Session, body: dict[str, Any], max_jobs: int) -> dict[str, Any]:
    """The run time of the experiment ``body`` (``POST /experiments``'s shape) would have, per
    variant and in all; ``Invalid`` with the experiment's own sentence when it cannot be
    planned."""
    runs = body.get("runs") or []
    refs = scene_refs(session, {r.get("scene_id") for r in runs if isinstance(r, dict)})
    try:
        the_plan = plan(ExperimentSpec.from_dict(body, refs), max_jobs)
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    vertices = dict(session.execute(select(Scene.id, Scene.num_vertices)
                                    .where(Scene.id.in_(list(refs)))).all())
    rates = measured_rates(session)
    per_variant: dict[str, dict[str, Any]] = {}
    for job in the_plan.jobs:
        mode = mode_of(job.settings.mask)
        rate, source = rate_for(rates, mode, int(vertices.get(job.scene.id) or 0))
        n = job.settings.iterations * len(job.prompts)
        v = per_variant.setdefault(job.variant, {"variant": job.variant, "jobs": 0,
                                                 "iterations": 0, "seconds": 0.0,
                                                 "mode": mode, "sources": set()})
        v["jobs"] += 1
        v["iterations"] += n
        v["seconds"] += n * rate
        v["sources"].add(source)
    variants = []
    for v in per_variant.values():
        sources = v.pop("sources")
        v["source"] = "measured" if sources == {"measured"} else "default"
        v["seconds_per_iteration"] = v["seconds"] / v["iterations"] if v["iterations"] else None
        v["seconds"] = round(v["seconds"], 3)
        variants.append(v)
    return {"jobs": len(the_plan.jobs), "seconds": round(sum(v["seconds"] for v in variants), 3),
            "variants": variants, "skipped": [s.to_dict() for s in the_plan.skipped],
            "measured_jobs": len(rates)}
