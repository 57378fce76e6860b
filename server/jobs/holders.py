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


#: ``(session, ids) -> the first holder of one of them, or None``.
JobHolder = Callable[[Session, Sequence[str]], Holder | None]
#: What a holder may hold: jobs, and results made elsewhere (``method_results``).
HELD = ("job", "result")

_holders: dict[tuple[str, str], JobHolder] = {}


def register_job_holder(kind: str, holder: JobHolder, of: str = "job") -> None:
    """Register (or replace) the holder of kind ``kind`` of jobs (or, with ``of="result"``,
    of results made elsewhere); called once per process."""
    if not kind:
        raise ValueError("a holder of jobs needs a kind (what a person calls it)")
    if of not in HELD:
        raise ValueError(f"a holder holds one of {', '.join(HELD)}, not {of!r}")
    _holders[(of, kind)] = holder


def holding(session: Session, ids: Sequence[str], of: str = "job") -> Holder | None:
    """The first registered holder of one of ``ids`` (jobs, or results with ``of="result"``;
    by kind's name), or None."""
    if not ids:
        return None
    for held, kind in sorted(_holders):
        if held != of:
            continue
        found = _holders[(held, kind)](session, ids)
        if found is not None:
            return found
    return None
