"""What holds a job, and deleting a job, a scene with its jobs, or an experiment with its jobs
(``DELETE /jobs/{id}``, ``DELETE /scenes/{id}``, ``DELETE /experiments/{id}`` and the retention
sweep, ``server.deletion.retention``).

A job may be held by experiments (``experiment_jobs``) and by studies (their assets and pairs
show its result files, which are not copies: deleting them would break the study's pages and its
export). Deleting an experiment deletes the jobs it created that no other experiment holds; a job
it reused (it was there before) stays, and a job another experiment also holds passes to that
experiment (its cell stops being "reused"), so that whoever is deleted last takes it. A study
that shows one of those jobs refuses the whole delete (409 naming it); nothing is changed then.
"""
from __future__ import annotations

from sqlalchemy import func, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core.errors import Conflict
from server.core.models import Experiment, ExperimentJob, Job, MethodResult, Scene
from server.core.storage import Storage
from server.jobs import lifecycle
from study_app.models import Asset, Pair, Study


def study_holding(session: Session, job_ids: list[str], results: bool = False
                  ) -> tuple[str, str] | None:
    """(id, name) of a study that shows one of the jobs (an asset or a pair of it), or None;
    with ``results``, the ids are of results made elsewhere (``method_results``)."""
    if not job_ids:
        return None
    if results:
        shown = (select(Asset.study_id).where(Asset.result_id.in_(job_ids))
                 .union(select(Pair.study_id).where(or_(Pair.result_a_id.in_(job_ids),
                                                        Pair.result_b_id.in_(job_ids)))))
    else:
        shown = (select(Asset.study_id).where(Asset.job_id.in_(job_ids))
                 .union(select(Pair.study_id).where(or_(Pair.job_a_id.in_(job_ids),
                                                        Pair.job_b_id.in_(job_ids)))))
    row = session.execute(select(Study.id, Study.name).where(Study.id.in_(shown))
                          .order_by(Study.id).limit(1)).first()
    return None if row is None else (str(row[0]), str(row[1]))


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
    study = study_holding(session, [result_id], results=True)
    return None if study is None else study_sentence(f"result {result_id!r}", study, "result")


def delete_result(session: Session, storage: Storage, result_id: str) -> bool:
    """Delete a result made elsewhere, its row and files; 409 naming the study that shows it.
    A result that does not exist is not an error (returns False): a retried DELETE has the same
    effect."""
    if session.get(MethodResult, result_id) is None:
        return False
    held = result_holder_sentence(session, result_id)
    if held is not None:
        raise Conflict(held)
    try:
        session.query(MethodResult).filter(MethodResult.id == result_id).delete(
            synchronize_session=False)
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(result_holder_sentence(session, result_id)
                       or f"result {result_id!r} is used by a study; delete the study first"
                       ) from None
    storage.delete(storage.method_result_prefix(result_id))
    return True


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


def delete_job(session: Session, storage: Storage, job_id: str) -> bool:
    """Cancel (if queued or running) and delete a job: its row, then its files.

    One transaction: a job an experiment or a study holds is refused (409) and left as it was.
    Deleting a job that does not exist is not an error (returns False): a retried DELETE has the
    same effect.
    """
    try:
        existed = bool(lifecycle.discard(session, [job_id]))
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(job_holder_sentence(session, job_id)
                       or f"job {job_id!r} is used by a study (its pairs show it); delete the "
                          "study first, or keep the job") from None
    storage.delete_job_files(job_id)
    return existed


def delete_scene(session: Session, storage: Storage, scene_id: str, cascade: bool = False) -> bool:
    """Delete a scene's row and files; with ``cascade`` its jobs (each cancelled first) and its
    uploaded results too.

    Without ``cascade`` a scene that jobs or results use is refused (409). One transaction: when a study
    uses the scene or one of its jobs, nothing is deleted (409). A scene that does not exist is
    not an error (returns False), so a retried DELETE has the same effect.
    """
    # The row is locked first, so an upload of the same file waits for this delete to commit
    # (``server.scenes.service._by_content``) and then stores the scene anew.
    session.execute(update(Scene).where(Scene.id == scene_id)
                    .values(content_hash=Scene.content_hash))
    job_ids = list(session.scalars(select(Job.id).where(Job.scene_id == scene_id)))
    result_ids = list(session.scalars(select(MethodResult.id)
                                      .where(MethodResult.scene_id == scene_id)))
    if (job_ids or result_ids) and not cascade:
        session.rollback()
        used = " and ".join(part for part in (
            f"{len(job_ids)} job(s)" if job_ids else "",
            f"{len(result_ids)} uploaded result(s)" if result_ids else "") if part)
        raise Conflict(f"scene {scene_id!r} is used by {used}; delete them first "
                       "or send DELETE /scenes/{id}?cascade=true")
    held = next(filter(None, (result_holder_sentence(session, r) for r in result_ids)), None)
    if held is not None:
        session.rollback()
        raise Conflict(held)
    try:
        session.query(MethodResult).filter(MethodResult.id.in_(result_ids)).delete(
            synchronize_session=False)
        lifecycle.discard(session, job_ids)
        existed = session.get(Scene, scene_id) is not None
        session.query(Scene).filter(Scene.id == scene_id).delete(synchronize_session=False)
        session.commit()
    except IntegrityError:
        session.rollback()
        held = next(filter(None, [*(job_holder_sentence(session, j) for j in job_ids),
                                  *(result_holder_sentence(session, r) for r in result_ids)]),
                    None)
        raise Conflict(held or f"scene {scene_id!r} or one of its jobs is used by a study (its "
                       "pairs show it); delete the study first") from None
    for job_id in job_ids:
        storage.delete_job_files(job_id)
    for result_id in result_ids:
        storage.delete(storage.method_result_prefix(result_id))
    storage.delete(storage.scene_prefix(scene_id))
    return existed
