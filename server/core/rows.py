"""Reading scene and job rows as the typed views every domain shares."""
from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core.errors import Conflict, Invalid, not_found
from server.core.models import Job, Scene
from server.core.schemas import JobStored, SceneStored

View = TypeVar("View", bound=BaseModel)
Row = TypeVar("Row")


def get_scene(session: Session, scene_id: str) -> SceneStored:
    row = session.get(Scene, scene_id)
    if row is None:
        raise not_found("scene", scene_id)
    return SceneStored.model_validate(row)


def get_job(session: Session, job_id: str) -> JobStored:
    row = session.get(Job, job_id)
    if row is None:
        raise not_found("job", job_id)
    session.refresh(row)
    return JobStored.model_validate(row)


#: The largest page offset a listing takes: beyond it PostgreSQL's OFFSET (a bigint) would fail.
MAX_OFFSET = 2**31 - 1


def check_offset(offset: int) -> int:
    """A listing's offset, or ``Invalid`` (422) beyond what the database takes."""
    if not 0 <= offset <= MAX_OFFSET:
        raise Invalid(f"offset must be between 0 and {MAX_OFFSET}, got {offset}")
    return offset


def page(session: Session, model: Any, view: type[View], limit: int, offset: int,
         **equal: Any) -> tuple[list[View], int]:
    """One page of ``model`` rows, newest first, filtered by the given column values (None: any)."""
    check_offset(offset)
    conditions = [getattr(model, column) == value for column, value in equal.items() if value]
    total = session.scalar(select(func.count()).select_from(model).where(*conditions)) or 0
    rows = session.scalars(select(model).where(*conditions)
                           .order_by(model.created_at.desc(), model.id).limit(limit).offset(offset))
    return [view.model_validate(r) for r in rows], total


def by_idempotency_key(session: Session, model: type[Row], key: str, req_hash: str) -> Row | None:
    """The ``model`` row stored under this Idempotency-Key (None: none); the same key sent with
    another request body is a conflict."""
    row = session.scalar(select(model).where(model.idempotency_key == key))  # type: ignore[attr-defined]
    if row is None:
        return None
    if row.request_hash and row.request_hash != req_hash:
        raise Conflict("this Idempotency-Key was already used for a different request")
    return row


def commit_or_existing(session: Session, model: type[Row], key: str | None,
                       req_hash: str) -> Row | None:
    """Commit the new row; None when it was stored. A concurrent request with the same
    Idempotency-Key that committed first makes the insert fail: its row is returned instead."""
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        if key:
            existing = by_idempotency_key(session, model, key, req_hash)
            if existing is not None:
                return existing
        raise
    return None
