"""The study as a holder of jobs and of results made elsewhere (``server.jobs.holders``): its
assets and pairs show their files, so a delete of those is refused while the study exists."""
from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from server.jobs.holders import Holder, register_job_holder
from study_app.models import Asset, Pair, Study


def study_holding(session: Session, job_ids: Sequence[str]) -> Holder | None:
    """The study that shows one of the jobs (an asset or a pair of it), or None."""
    ids = list(job_ids)
    shown = (select(Asset.study_id).where(Asset.job_id.in_(ids))
             .union(select(Pair.study_id).where(or_(Pair.job_a_id.in_(ids),
                                                    Pair.job_b_id.in_(ids)))))
    row = session.execute(select(Study.id, Study.name).where(Study.id.in_(shown))
                          .order_by(Study.id).limit(1)).first()
    return None if row is None else Holder("study", str(row[0]), str(row[1]))


def study_showing_results(session: Session, result_ids: Sequence[str]) -> Holder | None:
    """The study that shows one of the results made elsewhere (an asset or a pair), or None."""
    ids = list(result_ids)
    shown = (select(Asset.study_id).where(Asset.result_id.in_(ids))
             .union(select(Pair.study_id).where(or_(Pair.result_a_id.in_(ids),
                                                    Pair.result_b_id.in_(ids)))))
    row = session.execute(select(Study.id, Study.name).where(Study.id.in_(shown))
                          .order_by(Study.id).limit(1)).first()
    return None if row is None else Holder("study", str(row[0]), str(row[1]))


def register() -> None:
    """Wired by the processes that delete jobs: the app factory and the worker."""
    register_job_holder("study", study_holding)
    register_job_holder("study", study_showing_results, of="result")
