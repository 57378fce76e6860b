"""Guessing limits per client, and signed-out sessions, kept in the database.

The database is the one store every deployment has (the embedded ``lasst serve`` runs on
SQLite without Redis; several API processes share one PostgreSQL), so a limit holds across
processes and restarts.

Throttling (sign-in with the API token, participant codes, share links): a client address may fail
``limit`` times in a window of ``window_s`` seconds that starts at its first failure. Once it
has, every attempt of that kind, a right one too, is refused (429 with ``Retry-After``, the
seconds left of the window) until the window ends; a success ends the window (the count starts
again). Only failures are written: a client that gets it right costs one primary-key read.

The client address is the connection's (``request.client.host``); behind a reverse proxy run
uvicorn with ``--proxy-headers`` and ``--forwarded-allow-ips`` so that it is the caller's.

Revocation: signing out records the session id until the cookie would have expired anyway;
:func:`is_revoked` is checked wherever a session cookie is accepted.
"""
from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core.db import utcnow
from server.core.models import RevokedSession, Throttle

SIGN_IN = "sign-in"
PARTICIPANT_CODE = "participant-code"
SHARE_LINK = "share-link"


@dataclass(frozen=True)
class Limit:
    kind: str
    limit: int
    window_s: int

    def key(self, client: str | None) -> str:
        return f"{self.kind}:{(client or 'unknown')[:200]}"


def retry_after(session: Session, rule: Limit, client: str | None) -> int | None:
    """Seconds this client must wait before trying again (at least 1), or None: it may try."""
    row = session.get(Throttle, rule.key(client))
    if row is None or row.failures < rule.limit:
        return None
    left = (row.window_start + dt.timedelta(seconds=rule.window_s) - utcnow()).total_seconds()
    return math.ceil(left) if left > 0 else None


def record_failure(session: Session, rule: Limit, client: str | None) -> None:
    """Count one failure (committed): in the client's current window, else in a new one."""
    key, now = rule.key(client), utcnow()
    window_from = now - dt.timedelta(seconds=rule.window_s)
    for _ in range(3):  # a concurrent first failure of the same client inserts the row first
        res = session.execute(update(Throttle).where(Throttle.key == key,
                                                     Throttle.window_start > window_from)
                              .values(failures=Throttle.failures + 1))
        if res.rowcount:
            session.commit()
            return
        # No current window: drop an old one (and every other client's old ones, so the table
        # holds only live windows), then open this client's.
        session.execute(delete(Throttle).where(Throttle.window_start <= window_from))
        session.add(Throttle(key=key, failures=1, window_start=now))
        try:
            session.commit()
            return
        except IntegrityError:
            session.rollback()


def record_success(session: Session, rule: Limit, client: str | None) -> None:
    """A right answer ends the client's window."""
    if session.execute(delete(Throttle).where(Throttle.key == rule.key(client))).rowcount:
        session.commit()
    else:
        session.rollback()


def revoke(session: Session, session_id: str, expires_at: dt.datetime) -> None:
    """Refuse this web-app session from now on (committed; revoking twice is harmless)."""
    session.execute(delete(RevokedSession).where(RevokedSession.expires_at < utcnow()))
    if session.get(RevokedSession, session_id) is None:
        session.add(RevokedSession(session_id=session_id, expires_at=expires_at))
    try:
        session.commit()
    except IntegrityError:  # a concurrent sign-out of the same session
        session.rollback()


def is_revoked(session: Session, session_id: str) -> bool:
    return session.scalar(select(RevokedSession.session_id)
                          .where(RevokedSession.session_id == session_id)) is not None
