"""What holds a job, and deleting an experiment with its jobs (``DELETE /experiments/{id}`` and
the retention sweep).

A job may be held by experiments (``experiment_jobs``) and by studies (their assets and pairs
show its result files). The study's tables belong to a room above this layer, so they are found
through the shared metadata rather than imported: every table with a foreign key to ``jobs.id``
and a ``study_id`` column (present wherever the study room is installed).

Deleting an experiment deletes the jobs it created that no other experiment holds; a job it
reused (it was there before) stays, and a job another experiment also holds passes to that
experiment (its cell stops being "reused"), so that whoever is deleted last takes it. A study
that shows one of those jobs refuses the whole delete (409 naming it); nothing is changed then.
"""
from __future__ import annotations

import datetime as dt

from sqlalchemy import Table, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core import lifecycle
from server.core.db import Base, utcnow
from server.core.errors import Conflict
from server.core.models import TERMINAL_STATUSES, Experiment, ExperimentJob, Job
from server.core.storage import Storage


def _study_tables(target: str) -> list[Table]:
    return [t for t in Base.metadata.tables.values()
            if "study_id" in t.c and any(fk.column.table.name == target for fk in t.foreign_keys)]


def study_holding(session: Session, job_ids: list[str], target: str = "jobs"
                  ) -> tuple[str, str] | None:
    """(id, name) of a study that shows one of the jobs (or of the rows of ``target``, such as
    ``method_results``), or None."""
    studies = Base.metadata.tables.get("studies")
    if not job_ids or studies is None:
        return None
    for table in _study_tables(target):
        columns = [fk.parent for fk in table.foreign_keys if fk.column.table.name == target]
        for column in columns:
            row = session.execute(
                select(studies.c.id, studies.c.name)
                .join(table, table.c.study_id == studies.c.id)
                .where(column.in_(job_ids)).order_by(studies.c.id).limit(1)).first()
            if row is not None:
                return str(row[0]), str(row[1])
    return None


def experiment_holding(session: Session, job_id: str) -> tuple[str, str] | None:
    """(id, name) of an experiment whose cell the job is, or None."""
    row = session.execute(
        select(Experiment.id, Experiment.name).join(ExperimentJob)
        .where(ExperimentJob.job_id == job_id).order_by(Experiment.created_at).limit(1)).first()
    return None if row is None else (str(row[0]), str(row[1]))


def study_sentence(what: str, study: tuple[str, str], keep: str) -> str:
    return (f"{what} is shown by study '{study[1]}' ({study[0]}); delete the study first, or "
            f"keep the {keep}")


def job_holder_sentence(session: Session, job_id: str) -> str | None:
    """Why a job cannot be deleted: the experiment or the study holding it (None: neither)."""
    experiment = experiment_holding(session, job_id)
    if experiment is not None:
        return (f"job {job_id!r} is a cell of experiment '{experiment[1]}' ({experiment[0]}); "
                f"delete the experiment, which deletes its jobs")
    study = study_holding(session, [job_id])
    return None if study is None else study_sentence(f"job {job_id!r}", study, "job")


def result_holder_sentence(session: Session, result_id: str) -> str | None:
    """Why a result made by other code cannot be deleted: the study showing it (None: none)."""
    study = study_holding(session, [result_id], target="method_results")
    return None if study is None else study_sentence(f"result {result_id!r}", study, "result")


def delete_experiment(session: Session, storage: Storage, experiment_id: str) -> list[str]:
    """Delete the experiment, its cells and the jobs that go with it (rows in one transaction,
    then files); returns the deleted job ids. Conflict (409) when a study shows one of those
    jobs; an experiment that does not exist is not an error (nothing is deleted)."""
    experiment = session.get(Experiment, experiment_id)
    if experiment is None:
        return []
    cells = session.execute(select(ExperimentJob.job_id, ExperimentJob.reused)
                            .where(ExperimentJob.experiment_id == experiment_id)).all()
    created = {job_id for job_id, reused in cells if not reused}
    held_elsewhere = dict(session.execute(
        select(ExperimentJob.job_id, func.min(ExperimentJob.id))
        .where(ExperimentJob.job_id.in_(created), ExperimentJob.experiment_id != experiment_id)
        .group_by(ExperimentJob.job_id)).all())
    doomed = sorted(created - set(held_elsewhere))
    what = f"experiment '{experiment.name}' ({experiment_id})"
    study = study_holding(session, doomed)
    if study is not None:
        session.rollback()
        raise Conflict(study_sentence(f"a job of {what}", study, "experiment"))
    if held_elsewhere:
        session.execute(update(ExperimentJob).where(ExperimentJob.id.in_(held_elsewhere.values()))
                        .values(reused=False))
    session.delete(experiment)          # its cells go with it (cascade)
    session.flush()
    lifecycle.discard(session, doomed)
    try:
        session.commit()
    except IntegrityError:              # a study took one of the jobs meanwhile
        session.rollback()
        study = study_holding(session, doomed)
        raise Conflict(study_sentence(f"a job of {what}", study, "experiment") if study else
                       f"{what} cannot be deleted now: another row took one of its jobs") from None
    for job_id in doomed:
        storage.delete_job_files(job_id)
    return doomed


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
