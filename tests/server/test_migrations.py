"""Alembic: upgrade to head, downgrade to base and up again, on PostgreSQL and SQLite; the
models match the migrations (no autogenerate diff)."""
from __future__ import annotations

import os

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory

from server.core.migrate import alembic_config
from server.core.db import Base, make_engine

PG_BASE = os.environ.get("LASST_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


@pytest.fixture()
def pg_url():
    import psycopg

    schema = f"lasst_mig_{os.getpid()}"
    conn = psycopg.connect(PG_BASE.replace("postgresql+psycopg://", "postgresql://"), autocommit=True)
    conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    conn.execute(f'CREATE SCHEMA "{schema}"')
    yield f"{PG_BASE}?options=-csearch_path%3D{schema}"
    conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    conn.close()


@pytest.fixture()
def sqlite_url(tmp_path):
    return f"sqlite:///{tmp_path / 'mig.sqlite3'}"


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(sa.inspect(engine).get_table_names())
    finally:
        engine.dispose()


def _diff(url: str) -> list:
    import server.core.models  # noqa: F401
    import study_app.models  # noqa: F401
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return compare_metadata(MigrationContext.configure(conn), Base.metadata)
    finally:
        engine.dispose()


@pytest.mark.parametrize("backend", ["postgresql", "sqlite"])
def test_upgrade_downgrade(backend, request):
    url = request.getfixturevalue("pg_url" if backend == "postgresql" else "sqlite_url")
    cfg = alembic_config(url)
    script = ScriptDirectory.from_config(cfg)
    assert "0001_scenes_jobs" in {r.revision for r in script.walk_revisions()}

    command.upgrade(cfg, "0001_scenes_jobs")
    assert {"scenes", "jobs", "alembic_version"} <= _tables(url)

    command.upgrade(cfg, "head")
    assert {"scenes", "jobs", "experiments", "experiment_jobs"} <= _tables(url)
    assert _diff(url) == [], "models and migrations disagree"

    # The job columns the worker and the study app rely on exist.
    engine = make_engine(url)
    cols = {c["name"] for c in sa.inspect(engine).get_columns("jobs")}
    engine.dispose()
    assert {"settings", "idempotency_key", "cancel_requested", "attempts", "heartbeat_at",
            "result_dir", "clip_score"} <= cols

    command.downgrade(cfg, "0002_study_app")
    assert "studies" in _tables(url) and not {"experiments", "experiment_jobs"} & _tables(url)
    command.downgrade(cfg, "base")
    assert _tables(url) <= {"alembic_version"}
    command.upgrade(cfg, "head")
    assert {"scenes", "jobs"} <= _tables(url)
    command.downgrade(cfg, "base")
    assert _tables(url) <= {"alembic_version"}
