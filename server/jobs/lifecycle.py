"""The job lifecycle: the only code that changes a job's status.

::

    queued --claim--> running --succeed/fail/cancelled--> succeeded | failed | cancelled
      ^                  |
      +---- recover -----+   (its worker stopped: heartbeat stale, or its process is gone)
    queued --request_cancel--> cancelled;  running --request_cancel--> flag, the run stops

Every transition is one conditional ``UPDATE ... WHERE status ...`` so that two processes (a
route and a worker, two workers, a reaper and a worker) can never both win it. A running job is
owned by one *attempt* (``jobs.attempts`` at claim time); a worker may write progress or a final
status only while the row still carries its attempt number. Routes, the worker and the CLI call
these functions; nothing else writes ``jobs.status``.
"""
from __future__ import annotations

import datetime as dt
import logging
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Literal

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from lasst.report import RunReport

from server.core.db import utcnow
from server.core.errors import Conflict, Unavailable
from server.core.models import TERMINAL_STATUSES, Job, JobLosses, new_id
from server.core.rows import get_job
from server.core.schemas import JobStored
from server.core.settings import Settings
from server.core.storage import Storage
from server.jobs import queue

log = logging.getLogger("lasst.server")


def new_job(**fields: Any) -> Job:
    """An unsaved job row in the lifecycle's first state (queued, never attempted)."""
    now = utcnow()
    return Job(id=new_id(), status="queued", attempts=0, cancel_requested=False, created_at=now,
               enqueued_at=now, **fields)


# --- sending -------------------------------------------------------------------------------------
def send(job_ids: Iterable[str]) -> list[str]:
    """Send a message for each job; returns those sent (a failure is logged, not raised).

    Sending a job twice is harmless: only one claim can succeed, the other message is dropped.
    """
    sent = []
    for job_id in job_ids:
        try:
            queue.send_job(job_id)
            sent.append(job_id)
        except Exception as exc:  # noqa: BLE001 - any broker failure means "not sent"
            log.error("could not enqueue job %s: %s", job_id, exc)
    return sent


def enqueue_new(session: Session, job_id: str) -> None:
    """Send a just-created job; when the broker is unreachable the job is removed (a retry may
    create it again) and the client is told 503."""
    if send([job_id]):
        return
    session.execute(delete(Job).where(Job.id == job_id, Job.status == "queued", Job.attempts == 0))
    session.commit()
    raise Unavailable("the job queue (broker) is unreachable; try again later")


def enqueue_new_batch(session: Session, job_ids: list[str],
                      release: Callable[[Session], None]) -> None:
    """Send just-created jobs that belong together (an experiment's); when the broker does not
    take every one, ``release`` removes what refers to them, the jobs are removed (a message
    already sent finds no job and is dropped) and the client is told 503."""
    for job_id in job_ids:
        if not send([job_id]):
            break           # the broker is down: do not wait on it once per job
    else:
        return
    release(session)
    session.execute(delete(Job).where(Job.id.in_(job_ids), Job.status == "queued",
                                      Job.attempts == 0))
    session.commit()
    raise Unavailable("the job queue (broker) is unreachable; try again later")


def queued_job_ids(session: Session) -> list[str]:
    return list(session.scalars(select(Job.id).where(Job.status == "queued").order_by(Job.created_at)))


# --- the API side ------------------------------------------------------------------------------
def request_cancel(session: Session, job_id: str) -> JobStored:
    """Cancel a queued job at once; flag a running one (its task stops at the next iteration)."""
    res = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status == "queued")
        .values(status="cancelled", cancel_requested=True, finished_at=utcnow())
    )
    if res.rowcount == 0:
        session.execute(
            update(Job).where(Job.id == job_id, Job.status == "running").values(cancel_requested=True)
        )
    session.commit()
    job = get_job(session, job_id)
    if job.status in ("succeeded", "failed"):
        raise Conflict(f"job {job_id!r} already {job.status}; nothing to cancel")
    return job


def discard(session: Session, job_ids: list[str]) -> list[str]:
    """Cancel the given jobs and delete their rows, in the caller's transaction (not committed).

    A running job's worker finds its row gone at its next heartbeat and stops (its attempt no
    longer owns anything); the caller removes the files once the transaction committed. Returns
    the ids that existed.
    """
    if not job_ids:
        return []
    existing = list(session.scalars(select(Job.id).where(Job.id.in_(job_ids))))
    session.execute(
        update(Job).where(Job.id.in_(existing), Job.status.in_(("queued", "running")))
        .values(status="cancelled", cancel_requested=True, finished_at=utcnow())
    )
    session.execute(delete(Job).where(Job.id.in_(existing)))
    return existing


# --- the worker side ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Claim:
    job: JobStored
    attempt: int


def _stale(settings: Settings, stale_s: float | None = None):
    """Running jobs whose heartbeat stopped."""
    cutoff = utcnow() - dt.timedelta(
        seconds=settings.heartbeat_stale_s if stale_s is None else stale_s)
    return (Job.status == "running") & ((Job.heartbeat_at < cutoff) | Job.heartbeat_at.is_(None))


def _fail_exhausted(session: Session, settings: Settings, job_id: str, unowned) -> None:
    """The max-attempts rule: a job whose worker stopped ``max_attempts`` times fails."""
    session.execute(
        update(Job)
        .where(Job.id == job_id, unowned, Job.attempts >= settings.max_attempts)
        .values(status="failed", finished_at=utcnow(), worker=None,
                error=f"the job was started {settings.max_attempts} times and its worker "
                      "stopped each time")
    )


def claim(session: Session, settings: Settings, job_id: str, worker: str) -> Claim | None:
    """Take ownership of a queued job, or of a running one whose worker stopped beating.

    Returns None when the job is not (or no longer) ours to run: missing, finished, cancelled, or
    running under a live worker. A queued job whose cancel was requested becomes cancelled.
    """
    row = session.get(Job, job_id)
    if row is None:
        log.warning("job %s does not exist; dropping its message", job_id)
        return None
    session.refresh(row)
    if row.status in TERMINAL_STATUSES:
        return None
    if row.cancel_requested:
        session.execute(update(Job).where(Job.id == job_id, Job.status == "queued")
                        .values(status="cancelled", finished_at=utcnow()))
        session.commit()
        return None
    unowned = (Job.status == "queued") | _stale(settings)
    _fail_exhausted(session, settings, job_id, unowned)
    now = utcnow()
    res = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.cancel_requested.is_(False), unowned)
        .values(status="running", attempts=Job.attempts + 1, worker=worker,
                clip_model=settings.clip_model, started_at=now, heartbeat_at=now,
                finished_at=None, error=None, iteration=None, loss=None, category_index=None,
                category_name=None, phase="loading")
    )
    if res.rowcount != 1:
        session.commit()
        return None
    # an earlier attempt's curve is not this one's
    session.execute(delete(JobLosses).where(JobLosses.job_id == job_id))
    session.commit()
    job = get_job(session, job_id)
    return Claim(job=job, attempt=job.attempts)


def _owned(claim: Claim):
    return (Job.id == claim.job.id, Job.attempts == claim.attempt, Job.status == "running")


def heartbeat(session: Session, claim: Claim, progress: dict[str, Any] | None = None,
              losses: tuple[dict[str, Any], dict[str, Any]] | None = None
              ) -> tuple[bool, bool]:
    """Write progress + heartbeat (and, given, the loss curve and the estimate's clock, in the
    same transaction); returns (still_owned, cancel_requested)."""
    values: dict[str, Any] = {"heartbeat_at": utcnow()}
    if progress:
        values.update(progress)
    res = session.execute(update(Job).where(*_owned(claim)).values(**values))
    if res.rowcount != 1:
        session.rollback()
        return False, True
    if losses is not None:
        _write_losses(session, claim, *losses)
    session.commit()
    return True, cancel_requested(session, claim.job.id)


def record_losses(session: Session, claim: Claim, history: dict[str, Any],
                  clock: dict[str, Any]) -> bool:
    """The owned run's loss curve and clock, written once more before its final status."""
    owned = session.scalar(select(func.count()).select_from(Job).where(*_owned(claim)))
    if not owned:
        return False
    _write_losses(session, claim, history, clock)
    session.commit()
    return True


def _write_losses(session: Session, claim: Claim, history: dict[str, Any],
                  clock: dict[str, Any]) -> None:
    # one row per job, only ever written by its owning attempt: update, else insert
    values = {"attempt": claim.attempt, "history": history, "clock": clock,
              "updated_at": utcnow()}
    res = session.execute(update(JobLosses).where(JobLosses.job_id == claim.job.id)
                          .values(**values))
    if res.rowcount == 0:
        session.add(JobLosses(job_id=claim.job.id, **values))
        session.flush()


def cancel_requested(session: Session, job_id: str) -> bool:
    return bool(session.scalar(select(Job.cancel_requested).where(Job.id == job_id)))


#: The phase of a job that succeeded.
DONE_PHASE = "done"


def _finish(session: Session, claim: Claim, status: str, **values: Any) -> bool:
    values = {k: v for k, v in values.items() if v is not None}
    values.update(status=status, finished_at=utcnow(), error=values.get("error"))
    progress = values.pop("progress", None)
    if progress:
        values.update(progress)
    res = session.execute(update(Job).where(*_owned(claim)).values(**values))
    session.commit()
    return res.rowcount == 1


def _queued_s(job: JobStored) -> float | None:
    if job.started_at and job.created_at:
        return round((job.started_at - job.created_at).total_seconds(), 3)
    return None


def succeed(session: Session, claim: Claim, report: RunReport, *, result_dir: str,
            total_s: float | None, progress: dict[str, Any] | None = None) -> bool:
    """The owned run's result is in place: record its scores and timings from the run report.

    False when another attempt took the job over (nothing is written then).
    """
    timings = {
        "queued_s": _queued_s(claim.job),
        "total_s": total_s,
        "categories": [{"name": c.name, "preprocess_s": c.preprocess_seconds,
                        "optimize_s": c.optimize_seconds, "clip_score": c.clip_score}
                       for c in report.categories],
        # categories left unstyled (too few views), with why: the job's API and page show them
        "skipped": [{"name": c.name, "views_found": c.views_found, "min_views": c.min_views,
                     "ratio_bounds": list(c.ratio_bounds), "reason": c.reason}
                    for c in report.skipped],
    }
    # The run's last phase ends with it: a finished job is "done", whatever it reported last.
    return _finish(session, claim, "succeeded", clip_score=report.clip_score, timings=timings,
                   result_dir=result_dir, progress={**(progress or {}), "phase": DONE_PHASE})


def adopt(session: Session, storage: Storage, claim: Claim) -> bool | None:
    """Record a complete result that a killed attempt wrote but could not record.

    Returns None when there is none to adopt (no readable report), else what ``succeed`` says.
    """
    try:
        with storage.open(storage.report_key(claim.job.id)) as fh:
            report = RunReport.from_json(fh.read())
    except (OSError, ValueError):
        return None
    progress = None
    if report.categories:
        last, n = report.categories[-1], len(report.categories)
        progress = {"category_index": n, "category_count": n, "category_name": last.name[:64],
                    "iteration": last.iterations, "iterations": last.iterations}
    return succeed(session, claim, report, result_dir=storage.result_ref(claim.job.id),
                   total_s=None, progress=progress)


def fail(session: Session, claim: Claim, error: str,
         progress: dict[str, Any] | None = None) -> bool:
    return _finish(session, claim, "failed", error=error, progress=progress)


def cancelled(session: Session, claim: Claim, progress: dict[str, Any] | None = None) -> bool:
    return _finish(session, claim, "cancelled", progress=progress)


# --- recovery: queued jobs whose message the broker lost --------------------------------------
def resend_stranded(session: Session, settings: Settings,
                    waiting: Callable[[], int | None] = queue.waiting_count) -> list[str]:
    """Send again the queued jobs a broker lost (a Redis restarted without persistence).

    Only when the broker holds fewer messages than there are queued jobs, and only jobs queued
    longer than ``queued_resend_s``, oldest first, as many as are missing; their ``enqueued_at``
    moves to now, so each is sent at most once per period. A job whose message was not lost
    after all gets two, and the second finds nothing to claim: it still runs once.
    """
    queued = session.scalar(select(func.count()).select_from(Job).where(Job.status == "queued"))
    if not queued:
        return []
    held = waiting()
    if held is None or held >= queued:
        return []
    cutoff = utcnow() - dt.timedelta(seconds=settings.queued_resend_s)
    stale = list(session.scalars(
        select(Job.id).where(Job.status == "queued",
                             (Job.enqueued_at < cutoff) | Job.enqueued_at.is_(None))
        .order_by(Job.enqueued_at, Job.created_at).limit(queued - held)))
    if not stale:
        return []
    session.execute(update(Job).where(Job.id.in_(stale), Job.status == "queued")
                    .values(enqueued_at=utcnow()))
    session.commit()
    sent = send(stale)
    if sent:
        log.warning("re-sent %d queued job(s) the broker no longer held", len(sent))
    return sent


# --- recovery: jobs whose worker stopped ------------------------------------------------------
def recover(session: Session, settings: Settings, *, worker: str | None = None,
            stale_s: float | None = None,
            resend: Literal["requeued", "queued", "none"] = "requeued") -> list[str]:
    """Orphaned running jobs back to queued, then send messages; returns the ids sent.

    Orphaned: owned by ``worker`` (a process known to be gone), or else every running job whose
    heartbeat is older than ``stale_s`` (default ``heartbeat_stale_s``). An orphan with a cancel
    request becomes cancelled; one that used up ``max_attempts`` fails. ``resend="queued"`` sends
    every queued job, not only the ones put back (after a restart, or when a dead worker may
    have taken a message it never claimed: the SQLite broker does not redeliver); ``"none"``
    sends nothing (the next start re-sends every queued job).
    """
    orphaned = ((Job.status == "running") & (Job.worker == worker) if worker is not None
                else _stale(settings, stale_s))
    now = utcnow()
    requeued: list[str] = []
    for job_id in list(session.scalars(select(Job.id).where(orphaned))):
        session.execute(
            update(Job).where(Job.id == job_id, orphaned, Job.cancel_requested.is_(True))
            .values(status="cancelled", finished_at=now, worker=None)
        )
        _fail_exhausted(session, settings, job_id, orphaned)
        res = session.execute(
            update(Job).where(Job.id == job_id, orphaned)
            .values(status="queued", worker=None, enqueued_at=now)
        )
        session.commit()
        if res.rowcount == 1:
            log.warning("job %s: its worker stopped; queued again", job_id)
            requeued.append(job_id)
    if resend == "none":
        return []
    return send(queued_job_ids(session) if resend == "queued" else requeued)
