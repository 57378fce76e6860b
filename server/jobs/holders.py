"""What outside the jobs domain holds a job: a registry the composition root fills.

A domain that shows jobs it does not own (a study's assets and pairs show their result files)
registers a ``JobHolder``; a delete across domains (``server.deletion``) asks the registry which
of them holds the jobs it would delete, so it need not import the domains above it. The
database's foreign keys refuse such a delete in any case: the registry names who holds the job,
so the refusal is a sentence a person can act on.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sqlalchemy.orm import Session


@dataclass(frozen=True)
class Holder:
    kind: str       #: what holds the job, as a person calls it ("study")
    id: str
    name: str


#: ``(session, job ids) -> the first holder of one of them, or None``.
JobHolder = Callable[[Session, Sequence[str]], Holder | None]

_holders: dict[str, JobHolder] = {}


def register_job_holder(kind: str, holder: JobHolder) -> None:
    """Register (or replace) the holder of jobs of one kind; called once per process."""
    if not kind:
        raise ValueError("a holder of jobs needs a kind (what a person calls it)")
    _holders[kind] = holder


def holding(session: Session, job_ids: Sequence[str]) -> Holder | None:
    """The first registered holder of one of ``job_ids`` (by kind's name), or None."""
    if not job_ids:
        return None
    for kind in sorted(_holders):
        found = _holders[kind](session, job_ids)
        if found is not None:
            return found
    return None
