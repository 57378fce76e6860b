"""The service's one run-time estimator: how long a job will run, and when a queued one starts.

A run's time is three parts, each measured on this service's finished jobs (their worker's
clock, ``server.jobs.progress.RunClock``): the per-job fixed cost (loading the scene and the
model, exporting, baking, and whatever else the wall time holds beside the two below), the view
search, per category (the ``lasst`` sampling only), and the optimisation, per iteration. Jobs
are compared by rate class (the whole-room ``mask=none`` renders every vertex at every
iteration, the masked modes one category), device, and room size: the median of the
``NEAREST`` measured jobs of the class and device with the nearest vertex count answers each
part. Where the service has measured no such job, ``DEFAULTS`` answers (CPU figures of this
project's runs) and the basis says "default".

Every estimate carries its ``basis``: one sentence the pages show on hover.

The queue: jobs start in the order they were sent; each worker runs one at a time. A queued
job's expected start is when, running the jobs ahead of it one after another on the live
workers, a worker comes free (``queue_forecast``).
"""
from __future__ import annotations

import datetime as dt
import math
import statistics
from dataclasses import dataclass
from typing import Any, Iterable

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.models import Job, JobLosses, Scene

__all__ = ["DEFAULTS", "Estimate", "Measured", "Outlook", "duration_words", "estimate_run",
           "job_estimate", "measured_runs", "mode_of", "queue_forecast", "queue_outlook"]

#: When no job of the class is measured: (fixed seconds, search seconds per category, seconds
#: per iteration at no vertices, more per ``DEFAULT_VERTICES`` vertices), CPU, default image size.
DEFAULTS = {"masked": (12.0, 4.0, 0.5, 0.7), "none": (12.0, 0.0, 1.0, 2.5)}
DEFAULT_VERTICES = 50_000
#: How many of the nearest measured jobs (by vertex count) each part is the median of.
NEAREST = 5
#: Rooms within this factor (as a log) of a job's vertex count are "about its size".
SIZE_SPAN = math.log(2.0)
#: How many of the latest finished jobs are read.
RECENT_JOBS = 500


def mode_of(mask: str) -> str:
    """The rate class of a mask setting: the whole room (``none``) or one category at a time."""
    return "none" if mask == "none" else "masked"


def _device(settings: dict[str, Any] | None) -> str:
    return str((settings or {}).get("device") or "cpu")


@dataclass(frozen=True)
class Measured:
    """One finished job's parts: per job, per category's view search, per iteration."""

    mode: str
    device: str
    vertices: int
    fixed_s: float
    search_s: float
    iteration_s: float


@dataclass(frozen=True)
class Estimate:
    seconds: float
    fixed_s: float
    search_s: float  # per category
    iteration_s: float
    iterations: int  # in all (per category x categories)
    categories: int
    source: str  # "measured" or "default"
    basis: str

    def to_dict(self) -> dict[str, Any]:
        return {"seconds": round(self.seconds, 3), "fixed_s": round(self.fixed_s, 3),
                "search_s": round(self.search_s, 3), "iteration_s": round(self.iteration_s, 5),
                "source": self.source, "basis": self.basis}


def measure(settings: dict[str, Any], iterations: int, categories: int, vertices: int,
            wall_s: float, clock: dict[str, Any] | None) -> Measured | None:
    """A finished job's parts from its wall time and its worker's clock (None if unusable)."""
    n = iterations * categories
    if n <= 0 or wall_s <= 0 or not vertices:
        return None
    mode, device = mode_of(str(settings.get("mask", "gt"))), _device(settings)
    timed = int((clock or {}).get("iterations_timed") or 0)
    optimise = float((clock or {}).get("optimise_s") or 0.0)
    if timed <= 0 or optimise <= 0:
        return Measured(mode, device, int(vertices), 0.0, 0.0, wall_s / n)
    searches = [float(x) for x in (clock or {}).get("search_s") or []]
    search = sum(searches) / len(searches) if searches else 0.0
    fixed = max(0.0, wall_s - optimise - sum(searches))
    return Measured(mode, device, int(vertices), fixed, search, optimise / timed)


def measured_runs(session: Session) -> list[Measured]:
    """The parts of this service's latest succeeded jobs."""
    rows = session.execute(
        select(Job.settings, Job.iterations, Job.category_count, Job.started_at, Job.finished_at,
               Scene.num_vertices, JobLosses.clock)
        .join(Scene, Scene.id == Job.scene_id)
        .outerjoin(JobLosses, JobLosses.job_id == Job.id)
        .where(Job.status == "succeeded", Job.started_at.is_not(None),
               Job.finished_at.is_not(None))
        .order_by(Job.finished_at.desc()).limit(RECENT_JOBS)).all()
    out = []
    for settings, iterations, categories, started, finished, vertices, clock in rows:
        m = measure(settings or {}, iterations or 0, categories or 0, vertices or 0,
                    (finished - started).total_seconds(), clock)
        if m is not None:
            out.append(m)
    return out


def duration_words(seconds: float) -> str:
    """A duration as the bases write it ("12.5 s", "3.2 min")."""
    return f"{seconds:.1f} s" if seconds < 60 else f"{seconds / 60:.1f} min"


def estimate_run(runs: list[Measured], mask: str, device: str, vertices: int, iterations: int,
                 categories: int, searches: bool = True) -> Estimate:
    """The run time of a job of ``categories`` x ``iterations`` on a room of ``vertices``."""
    mode = mode_of(mask)
    n = max(0, iterations) * max(1, categories)
    k = max(1, categories) if searches else 0
    mine = [r for r in runs if r.mode == mode and r.device == device]
    alike = [r for r in mine if abs(math.log(max(r.vertices, 1) / max(vertices, 1))) <= SIZE_SPAN]
    mine = alike or mine  # rooms of about this size, where the service measured any
    if mine:
        mine.sort(key=lambda r: abs(math.log(max(r.vertices, 1) / max(vertices, 1))))
        near = mine[:NEAREST]
        fixed = statistics.median(r.fixed_s for r in near)
        search = statistics.median(r.search_s for r in near)
        per_it = statistics.median(r.iteration_s for r in near)
        source = "measured"
        lo, hi = min(r.vertices for r in near), max(r.vertices for r in near)
        sizes = f"{lo:,}" if lo == hi else f"{lo:,} to {hi:,}"
        where = (f"the median of {len(near)} job{'' if len(near) == 1 else 's'} measured on this "
                 f"service (mask {'none' if mode == 'none' else 'per category'}, {device}, "
                 f"{sizes} vertices)")
    else:
        fixed, search, at_zero, per_size = DEFAULTS[mode]
        per_it = at_zero + per_size * max(vertices, 0) / DEFAULT_VERTICES
        source = "default"
        where = (f"default CPU figures (no job of this kind measured on {device} here yet) for "
                 f"{vertices:,} vertices")
    seconds = fixed + k * search + n * per_it
    parts = [f"{duration_words(fixed)} per job (loading, export)"]
    if k:
        parts.append(f"{k} view search{'' if k == 1 else 'es'} × {duration_words(search)}")
    parts.append(f"{n} iterations × {per_it:.3f} s")
    basis = f"{' + '.join(parts)}: {where}"
    return Estimate(seconds, fixed, search, per_it, n, max(1, categories), source, basis)


def job_estimate(runs: list[Measured], settings: dict[str, Any], vertices: int,
                 categories: int) -> Estimate:
    """A job's estimate from its stored settings."""
    return estimate_run(runs, str(settings.get("mask", "gt")), _device(settings), vertices,
                        int(settings.get("iterations") or 0), categories,
                        searches=settings.get("sampling", "lasst") == "lasst")


@dataclass(frozen=True)
class Forecast:
    position: int  # 1: the next to start
    ahead: int  # jobs running or queued before it
    start_in_s: float
    expected_start_at: dt.datetime
    estimate: Estimate
    basis: str


@dataclass(frozen=True)
class Outlook:
    """The queue as ``queue_forecast`` sees it: each queued job's forecast (under ``None``: a
    job sent now), and the seconds until each running or queued job ends."""

    forecasts: dict[str | None, Forecast]
    ends_in_s: dict[str, float]
    workers: int


def queue_forecast(session: Session, workers: int, now: dt.datetime,
                   runs: list[Measured] | None = None,
                   time_left: dict[str, float] | None = None) -> dict[str, Forecast]:
    """Per queued job (by id): its place in the queue and its expected start.

    The running jobs' time left is ``time_left``'s where given (the worker's clock), else their
    estimate less the time they ran; the queued ones follow in the order they were sent, each
    taking the first worker that comes free. Under the key ``None``: a job sent now.
    """
    return queue_outlook(session, workers, now, runs, time_left).forecasts


def queue_outlook(session: Session, workers: int, now: dt.datetime,
                  runs: list[Measured] | None = None,
                  time_left: dict[str, float] | None = None) -> Outlook:
    """``queue_forecast``'s forecasts, with when each running or queued job ends (a running
    one: its time left; a queued one: its expected start plus its estimate)."""
    runs = measured_runs(session) if runs is None else runs
    rows = session.execute(
        select(Job.id, Job.status, Job.settings, Job.category_count, Job.started_at,
               Scene.num_vertices)
        .join(Scene, Scene.id == Job.scene_id)
        .where(Job.status.in_(("queued", "running")))
        .order_by(Job.enqueued_at.is_(None), Job.enqueued_at, Job.created_at, Job.id)).all()
    slots = []
    queued = []
    ends: dict[str, float] = {}
    for job_id, status, settings, categories, started, vertices in rows:
        est = job_estimate(runs, settings or {}, int(vertices or 0), int(categories or 1))
        if status == "running":
            left = (time_left or {}).get(job_id)
            if left is None:
                ran = (now - _aware(started)).total_seconds() if started else 0.0
                left = max(0.0, est.seconds - ran)
            slots.append(left)
            ends[job_id] = left
        else:
            queued.append((job_id, est))
    running = len(slots)
    slots = sorted(slots)[-max(1, workers):] if len(slots) > max(1, workers) else slots
    slots += [0.0] * (max(1, workers) - len(slots))
    out: dict[str, Forecast] = {}
    for i, (job_id, est) in enumerate(queued):
        slot = min(range(len(slots)), key=slots.__getitem__)
        start = slots[slot]
        basis = (f"{running} running and {i} queued ahead, on {max(1, workers)} worker"
                 f"{'' if max(1, workers) == 1 else 's'}; this job's run: {est.basis}")
        out[job_id] = Forecast(i + 1, running + i, start, now + dt.timedelta(seconds=start),
                               est, basis)
        slots[slot] = start + est.seconds
        ends[job_id] = start + est.seconds
    start = min(slots)
    nothing = Estimate(0.0, 0.0, 0.0, 0.0, 0, 1, "measured", "")
    out[None] = Forecast(len(queued) + 1, running + len(queued), start,  # type: ignore[index]
                         now + dt.timedelta(seconds=start), nothing,
                         f"{running} running and {len(queued)} queued ahead")
    return Outlook(out, ends, max(1, workers))


def _aware(t: dt.datetime) -> dt.datetime:
    return t if t.tzinfo else t.replace(tzinfo=dt.timezone.utc)


def total_seconds(estimates: Iterable[Estimate]) -> float:
    return sum(e.seconds for e in estimates)
