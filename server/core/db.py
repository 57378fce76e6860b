"""Database plumbing shared by the API, the worker, the study app and Alembic.

* ``Base``: the declarative base every table of the project derives from (study_app too).
* ``make_engine(url)``: an engine with sensible settings for SQLite (WAL, busy timeout, foreign
  keys) and PostgreSQL (pre-ping).
* ``get_engine()`` / ``get_sessionmaker()``: per-process singletons built from ``Settings``; a
  forked worker child gets its own engine, never the parent's connections.
* ``session_scope()``: a context manager for code outside a request (worker, CLI).
"""
from __future__ import annotations

import datetime as dt
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy.exc import DBAPIError
from sqlalchemy import DateTime, MetaData, create_engine, event
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import DeclarativeBase, Session, sessionmaker
from sqlalchemy.types import TypeDecorator

from server.core.settings import get_settings

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


class UTCDateTime(TypeDecorator):
    """A timezone-aware UTC timestamp on every backend (SQLite drops the zone; this restores it)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            value = value.replace(tzinfo=dt.timezone.utc)
        value = value.astimezone(dt.timezone.utc)
        if dialect.name == "sqlite":
            return value.replace(tzinfo=None)
        return value

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=dt.timezone.utc)
        return value.astimezone(dt.timezone.utc)


def _sqlite_pragmas(dbapi_connection, connection_record) -> None:  # pragma: no cover - trivial
    cur = dbapi_connection.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute("PRAGMA busy_timeout=30000")
    cur.close()


def make_engine(url: str) -> Engine:
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database
        if database and database != ":memory:":
            os.makedirs(os.path.dirname(os.path.abspath(database)), exist_ok=True)
        pooled = {"pool_timeout": get_settings().db_pool_timeout_s} if (
            database and database != ":memory:") else {}
        engine = create_engine(
            url,
            connect_args={"check_same_thread": False, "timeout": 30},
            future=True,
            **pooled,
        )
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    settings = get_settings()
    # A short pool timeout: a request that finds every connection busy is answered 503 with
    # Retry-After (server.core.request_guards) instead of queueing for half a minute.
    return create_engine(url, pool_pre_ping=True, pool_size=settings.db_pool_size,
                         max_overflow=settings.db_max_overflow,
                         pool_timeout=settings.db_pool_timeout_s, future=True)


_lock = threading.Lock()
_engines: dict[tuple[int, str], Engine] = {}
_sessionmakers: dict[tuple[int, str], sessionmaker] = {}


def get_engine(url: str | None = None) -> Engine:
    url = url or get_settings().resolved_database_url
    key = (os.getpid(), url)
    with _lock:
        engine = _engines.get(key)
        if engine is None:
            engine = make_engine(url)
            _engines[key] = engine
        return engine


def get_sessionmaker(url: str | None = None) -> sessionmaker:
    url = url or get_settings().resolved_database_url
    key = (os.getpid(), url)
    engine = get_engine(url)
    with _lock:
        maker = _sessionmakers.get(key)
        if maker is None:
            maker = sessionmaker(bind=engine, expire_on_commit=False, future=True)
            _sessionmakers[key] = maker
        return maker


def dispose_engines() -> None:
    with _lock:
        for (pid, _), engine in list(_engines.items()):
            if pid == os.getpid():
                engine.dispose()
        _engines.clear()
        _sessionmakers.clear()


@contextmanager
def session_scope() -> Iterator[Session]:
    """A session that commits on success and rolls back on error."""
    session = get_sessionmaker()()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def get_session() -> Iterator[Session]:
    """FastAPI dependency: one session per request. Closing it never raises: on a connection
    the database dropped, the rollback of the close fails, and the connection is discarded
    instead (the request's own error, a 503, is the answer)."""
    session = get_sessionmaker()()
    try:
        yield session
    finally:
        try:
            session.close()
        except DBAPIError:
            session.invalidate()
