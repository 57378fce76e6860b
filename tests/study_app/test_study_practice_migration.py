"""Alembic revision ``0008_participant_practice`` on PostgreSQL and SQLite: participants who
enrolled before it count as having done the practice (they started without one), and a
downgrade removes the column while the rows stay."""
from __future__ import annotations

import sqlalchemy as sa
from alembic import command

from server.core.db import make_engine
from server.core.migrate import alembic_config
from test_study_migration import url  # noqa: F401  (PostgreSQL and SQLite, each fresh)


def _scalar(url_: str, sql: str):
    engine = make_engine(url_)
    try:
        with engine.connect() as c:
            return c.execute(sa.text(sql)).scalar_one()
    finally:
        engine.dispose()


def _has_column(url_: str) -> bool:
    engine = make_engine(url_)
    try:
        return "practice_done_at" in {c["name"] for c in
                                      sa.inspect(engine).get_columns("study_participants")}
    finally:
        engine.dispose()


def test_0008_marks_earlier_participants_done_and_downgrades(url):  # noqa: F811
    cfg = alembic_config(url)
    command.upgrade(cfg, "0007_scene_content_hash")
    assert not _has_column(url)
    engine = make_engine(url)
    with engine.begin() as c:
        c.execute(sa.text(
            "INSERT INTO studies (id, name, title, consent_text, group_size, "
            "groups_per_participant, catch_trials, exclusion_enabled, max_catch_failure_rate, "
            "draw_seq, created_at) VALUES ('s1', 'old', 't', 'c', 30, 10, 0, true, 0.25, 0, "
            "'2025-12-12 00:00:00')"))
        c.execute(sa.text(
            "INSERT INTO study_participants (study_id, code, completion_code, consented_at) "
            "VALUES ('s1', 'AAAAA-BBBBB', 'C0DE', '2025-12-13 10:00:00')"))
    engine.dispose()
    command.upgrade(cfg, "0008_participant_practice")
    assert _has_column(url)
    assert _scalar(url, "SELECT COUNT(*) FROM study_participants "
                        "WHERE practice_done_at = consented_at") == 1
    command.downgrade(cfg, "0007_scene_content_hash")
    assert not _has_column(url)
    assert _scalar(url, "SELECT code FROM study_participants") == "AAAAA-BBBBB"
