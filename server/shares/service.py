"""Share links: make one for a job or an experiment, list and revoke them, and open one.

A link is ``/app/shared/<token>``: the token is ``secrets.token_urlsafe`` (256 bits), of which the
database keeps only the SHA-256, so the link is shown once, when it is made. Opening it checks
the hash, the revocation and the expiry; a link that does not open counts as a failed guess of
the client's (``server.core.throttle``, kind ``share-link``) and answers 404, the same for an
unknown, a revoked and an expired link. A client over its limit gets 429, a live link too, until
its window ends; a link that opens does not end the window (a guesser holding one live link
gains nothing from it).

What a link opens: its job (and the job's scene), or its experiment (every job that is one of its
cells, and their scenes); anything else through the same token is 404.
"""
from __future__ import annotations

import datetime as dt
import hashlib
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core import throttle
from server.core.db import utcnow
from server.core.errors import NotFound, ServiceError, not_found
from server.core.models import Experiment, ExperimentJob, Job, Share
from server.core.rows import get_job
from server.core.schemas import JobStored
from server.core.settings import Settings
from server.shares.schemas import ShareCreate, ShareCreated, SharePublic, SharedView

#: Where a link opens its page (the web app's read-only view).
PAGE_PREFIX = "/app/shared/"
#: Bytes of randomness in a token (43 URL-safe characters).
TOKEN_BYTES = 32
#: Tokens are never longer than this (a longer one is no token: 404 without a database read).
MAX_TOKEN = 128
#: The one answer to a link that does not open, whatever the reason (nothing to learn from it).
CLOSED = "this share link does not exist, was revoked or has expired"


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _aware(t: dt.datetime) -> dt.datetime:
    return t if t.tzinfo is not None else t.replace(tzinfo=dt.timezone.utc)


def state(share: Share, now: dt.datetime | None = None) -> str:
    if share.revoked_at is not None:
        return "revoked"
    return "expired" if _aware(share.expires_at) <= (now or utcnow()) else "active"


def target_id(share: Share) -> str:
    return share.job_id if share.kind == "job" else share.experiment_id


def public(share: Share) -> SharePublic:
    return SharePublic(id=share.id, kind=share.kind, target_id=target_id(share),
                       created_at=share.created_at, expires_at=share.expires_at,
                       revoked_at=share.revoked_at, state=state(share))


def _check_target(session: Session, kind: str, target: str) -> None:
    model = Job if kind == "job" else Experiment
    if len(target) > 36 or session.get(model, target) is None:
        raise not_found(kind, target)


def create_share(session: Session, body: ShareCreate) -> ShareCreated:
    """A new link to the body's job or experiment (404 when there is none), living
    ``body.lifetime_s`` seconds from now; its token is in the answer and nowhere else."""
    _check_target(session, body.kind, body.target_id)
    token = secrets.token_urlsafe(TOKEN_BYTES)
    now = utcnow()
    row = Share(kind=body.kind, token_hash=token_hash(token), created_at=now,
                expires_at=now + dt.timedelta(seconds=body.lifetime_s),
                job_id=body.target_id if body.kind == "job" else None,
                experiment_id=body.target_id if body.kind == "experiment" else None)
    session.add(row)
    session.commit()
    return ShareCreated(**public(row).model_dump(), token=token, url=PAGE_PREFIX + token)


def list_shares(session: Session, kind: str | None = None,
                target: str | None = None) -> list[SharePublic]:
    """The links (newest first), of one job or experiment when ``kind`` and ``target`` say so."""
    q = select(Share).order_by(Share.created_at.desc(), Share.id)
    if kind is not None:
        q = q.where(Share.kind == kind)
    if target is not None:
        q = q.where((Share.job_id == target) | (Share.experiment_id == target))
    return [public(s) for s in session.scalars(q.limit(1000))]


def revoke_share(session: Session, share_id: str) -> SharePublic:
    """The link no longer opens anything, from now on (revoking it again changes nothing)."""
    row = session.get(Share, share_id) if len(share_id) <= 36 else None
    if row is None:
        raise not_found("share", share_id)
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        session.commit()
    return public(row)


def _limit(settings: Settings) -> throttle.Limit:
    return throttle.Limit(throttle.SHARE_LINK, settings.share_failures, settings.throttle_window_s)


def open_share(session: Session, settings: Settings, token: str, client: str | None) -> Share:
    """The live link ``token`` opens; else 404 (counted against ``client``), or 429 while the
    client is over its limit."""
    rule = _limit(settings)
    wait = throttle.retry_after(session, rule, client)
    if wait is not None:
        raise ServiceError(f"too many share links that do not open from this address; try again "
                           f"in {wait} seconds", status_code=429, retry_after_s=wait)
    row = None
    if token and len(token) <= MAX_TOKEN:
        row = session.scalar(select(Share).where(Share.token_hash == token_hash(token)))
    if row is None or state(row) != "active":
        throttle.record_failure(session, rule, client)
        raise NotFound(CLOSED)
    return row


def shared_job_ids(session: Session, share: Share) -> list[str]:
    """Every job the link opens: its job, or its experiment's cells (in the cells' order)."""
    if share.kind == "job":
        return [share.job_id]
    rows = session.scalars(select(ExperimentJob.job_id)
                           .where(ExperimentJob.experiment_id == share.experiment_id)
                           .order_by(ExperimentJob.id))
    return list(dict.fromkeys(rows))


def shared_job(session: Session, share: Share, job_id: str) -> JobStored:
    """One job the link opens (404 for any other)."""
    if job_id not in shared_job_ids(session, share):
        raise not_found("job", job_id)
    return get_job(session, job_id)


def shared_scene_ids(session: Session, share: Share) -> list[str]:
    ids = shared_job_ids(session, share)
    if not ids:
        return []
    rows = session.scalars(select(Job.scene_id).where(Job.id.in_(ids)).order_by(Job.created_at))
    return list(dict.fromkeys(rows))


def shared_scene(session: Session, share: Share, scene_id: str) -> str:
    """The id of a scene one of the link's jobs runs on (404 for any other)."""
    if scene_id not in shared_scene_ids(session, share):
        raise not_found("scene", scene_id)
    return scene_id


def shared_experiment(session: Session, share: Share, experiment_id: str) -> Experiment:
    """The link's experiment (404 for any other, and for a job's link)."""
    if share.kind != "experiment" or share.experiment_id != experiment_id:
        raise not_found("experiment", experiment_id)
    row = session.get(Experiment, experiment_id)
    if row is None:
        raise not_found("experiment", experiment_id)
    return row


def shared_view(session: Session, share: Share) -> SharedView:
    return SharedView(kind=share.kind, target_id=target_id(share), expires_at=share.expires_at,
                      job_ids=shared_job_ids(session, share),
                      scene_ids=shared_scene_ids(session, share))
