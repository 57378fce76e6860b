"""The retention sweep (``LASST_RESULT_TTL_DAYS``): finished jobs and experiments older than the
limit are deleted with their files, by the rules of ``server.deletion.cascade``; what a study
shows stays."""
from __future__ import annotations

import datetime as dt

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core.db import session_scope, utcnow
from server.core.errors import Conflict
from server.core.models import TERMINAL_STATUSES, Experiment, ExperimentJob, Job
from server.core.storage import Storage
from server.deletion.cascade import delete_experiment
from server.jobs import lifecycle


def expired_job_ids(session: Session, older_than: dt.datetime, limit: int = 100) -> list[str]:
    """Finished jobs (succeeded, failed, cancelled) that finished before ``older_than``; a cell
    of an experiment expires with its experiment, not on its own."""
    return list(session.scalars(
        select(Job.id).where(Job.status.in_(TERMINAL_STATUSES), Job.finished_at < older_than,
                             Job.id.not_in(select(ExperimentJob.job_id)))
        .order_by(Job.finished_at).limit(limit)))


def delete_expired(session: Session, storage: Storage, ttl_days: float) -> list[str]:
    """Delete finished jobs older than ``ttl_days`` with their files; returns their ids.

    Each job is its own transaction; one a study uses stays (its pairs show its results).
    """
    cutoff = utcnow() - dt.timedelta(days=ttl_days)
    deleted: list[str] = []
    for job_id in expired_job_ids(session, cutoff):
        try:
            lifecycle.discard(session, [job_id])
            session.commit()
        except IntegrityError:
            session.rollback()
            continue
        storage.delete_job_files(job_id)
        deleted.append(job_id)
    return deleted


def expired_experiment_ids(session: Session, older_than: dt.datetime, limit: int = 100) -> list[str]:
    """Experiments created before ``older_than`` whose every job is finished, the last one
    before ``older_than`` (the jobs' retention rule, for the experiment as a whole)."""
    unfinished = (select(ExperimentJob.experiment_id).join(Job)
                  .where(Job.status.not_in(TERMINAL_STATUSES)))
    recent = (select(ExperimentJob.experiment_id).join(Job)
              .where(Job.finished_at >= older_than))
    return list(session.scalars(
        select(Experiment.id).where(Experiment.created_at < older_than,
                                    Experiment.id.not_in(unfinished), Experiment.id.not_in(recent))
        .order_by(Experiment.created_at).limit(limit)))


def delete_expired_experiments(session: Session, storage: Storage, ttl_days: float) -> list[str]:
    """The sweep: delete experiments (with their jobs) finished ``ttl_days`` ago; one a study
    shows stays, as its jobs do. Returns the deleted experiments' ids."""
    cutoff = utcnow() - dt.timedelta(days=ttl_days)
    deleted = []
    for experiment_id in expired_experiment_ids(session, cutoff):
        try:
            delete_experiment(session, storage, experiment_id)
        except Conflict:
            continue
        deleted.append(experiment_id)
    return deleted


def sweep(storage: Storage, ttl_days: float) -> list[str]:
    """One pass: expired jobs, then expired experiments (each in its own session); returns the
    ids deleted."""
    with session_scope() as session:
        deleted = delete_expired(session, storage, ttl_days)
    with session_scope() as session:
        return deleted + delete_expired_experiments(session, storage, ttl_days)
