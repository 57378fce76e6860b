"""Alembic revision ``0004_study_crowd`` on PostgreSQL and SQLite: a study made under
``0002_study_app`` gains the new columns with their defaults, and a downgrade removes them again
while the rows stay."""
from __future__ import annotations

import os
import secrets

import pytest
import sqlalchemy as sa
from alembic import command

from server.core.db import make_engine
from server.core.migrate import alembic_config

PG_BASE = os.environ.get("LASST_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
NEW = {"studies": {"status", "lease_minutes", "platform", "completion_url", "return_url"},
       "study_pairs": {"context_key"},
       "study_participants": {"platform_study_id", "platform_session_id", "is_preview",
                              "enrol_address"},
       "study_groups": {"lease_expires_at"},
       "study_trials": {"token_original", "token_left", "token_right"}}


@pytest.fixture(params=["postgresql", "sqlite"])
def url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'crowd.sqlite3'}"
        return
    schema = f"study_mig_{secrets.token_hex(4)}"
    admin = sa.create_engine(PG_BASE, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
    yield f"{PG_BASE}?options=-csearch_path%3D{schema}"
    with admin.connect() as c:
        c.execute(sa.text(f'DROP SCHEMA "{schema}" CASCADE'))
    admin.dispose()


def _columns(url: str) -> dict[str, set[str]]:
    engine = make_engine(url)
    try:
        insp = sa.inspect(engine)
        return {t: {c["name"] for c in insp.get_columns(t)} for t in NEW}
    finally:
        engine.dispose()


def test_0004_upgrade_defaults_and_downgrade(url):
    cfg = alembic_config(url)
    command.upgrade(cfg, "0002_study_app")
    assert all(not (NEW[t] & cols) for t, cols in _columns(url).items())
    engine = make_engine(url)
    with engine.begin() as c:
        c.execute(sa.text(
            "INSERT INTO studies (id, name, title, consent_text, group_size, "
            "groups_per_participant, catch_trials, exclusion_enabled, max_catch_failure_rate, "
            "draw_seq, created_at) VALUES ('s1', 'old', 't', 'c', 30, 10, 0, true, 0.25, 0, "
            "'2025-12-12 00:00:00')"))
    engine.dispose()
    command.upgrade(cfg, "0004_study_crowd")
    assert all(NEW[t] <= cols for t, cols in _columns(url).items())
    engine = make_engine(url)
    with engine.connect() as c:
        row = c.execute(sa.text("SELECT status, lease_minutes, platform, completion_url "
                                "FROM studies WHERE id = 's1'")).one()
    engine.dispose()
    assert tuple(row) == ("open", 60, "none", None)
    command.downgrade(cfg, "0002_study_app")
    assert all(not (NEW[t] & cols) for t, cols in _columns(url).items())
    engine = make_engine(url)
    with engine.connect() as c:
        assert c.execute(sa.text("SELECT name FROM studies")).scalar_one() == "old"
    engine.dispose()
    command.upgrade(cfg, "head")
    assert all(NEW[t] <= cols for t, cols in _columns(url).items())
