"""The study as a holder of jobs (``server.jobs.holders``): its assets and pairs show their
result files, so a delete of those jobs is refused while the study exists."""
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


def register() -> None:
    """Wired by the processes that delete jobs: the app factory and the worker."""
    register_job_holder("study", study_holding)
