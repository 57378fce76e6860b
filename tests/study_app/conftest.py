"""Fixtures of the study-app tests: a PostgreSQL schema of their own, migrated by Alembic, a data
directory, and synthetic scenes with succeeded jobs (real rows, real result OBJ files).

PostgreSQL: 127.0.0.1:5432, database ``test`` (override with ``LASST_TEST_PG_URL``). Each test
session works in a fresh schema ``study_<random>`` (``search_path`` set through the connection
options), dropped at the end, so it never touches tables of other test suites.
"""
from __future__ import annotations

import os
import secrets
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from study_fixtures import TOKEN, World

PG_BASE = os.environ.get("LASST_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def _pg_available() -> bool:
    try:
        eng = create_engine(PG_BASE)
        with eng.connect() as c:
            c.execute(text("SELECT 1"))
        eng.dispose()
        return True
    except Exception:  # noqa: BLE001
        return False


@pytest.fixture(scope="session")
def pg_url():
    if not _pg_available():
        pytest.fail(f"PostgreSQL is not reachable at {PG_BASE} (the study tests need it)")
    schema = f"study_{secrets.token_hex(4)}"
    admin = create_engine(PG_BASE, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = f"{PG_BASE}?options=-csearch_path%3D{schema}"
    yield url
    from server.core.db import dispose_engines

    dispose_engines()
    with admin.connect() as c:
        c.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
    admin.dispose()


@pytest.fixture(scope="session")
def study_env(pg_url, tmp_path_factory):
    """Environment of the service (for this process and for uvicorn subprocesses), migrated DB."""
    data_dir = tmp_path_factory.mktemp("study-data")
    env = {
        "LASST_DATABASE_URL": pg_url,
        "LASST_DATA_DIR": str(data_dir),
        "LASST_API_TOKEN": TOKEN,
        "LASST_RECOVER_ON_STARTUP": "false",
        "LASST_BROKER_URL": f"sqla+sqlite:///{data_dir / 'broker.sqlite3'}",
    }
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    from server.core.db import dispose_engines
    from server.core.settings import reset_settings_cache

    reset_settings_cache()
    dispose_engines()

    from alembic import command
    from alembic.config import Config

    root = Path(__file__).resolve().parents[2]
    cfg = Config(str(root / "alembic.ini"))
    cfg.set_main_option("script_location", str(root / "migrations"))
    cfg.set_main_option("sqlalchemy.url", pg_url.replace("%", "%%"))
    cfg.attributes["configure_logger"] = False
    command.upgrade(cfg, "head")
    yield {**env, "data_dir": data_dir}
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    reset_settings_cache()
    dispose_engines()


@pytest.fixture
def app(study_env):
    """The service's FastAPI app, on the study tests' database and data directory."""
    from server.app import app as the_app
    return the_app


@pytest.fixture
def session(study_env):
    from server.core.db import get_sessionmaker

    s = get_sessionmaker()()
    yield s
    s.close()


@pytest.fixture(scope="session")
def room_cache():
    return {}


STUDY_TABLES = ["study_choices", "study_trials", "study_groups", "study_participants",
                "study_pairs", "study_assets", "study_comparisons", "studies", "jobs", "scenes"]


@pytest.fixture
def world(session, study_env, room_cache):
    """A World over empty tables (pairs are drawn from *all* succeeded jobs of the database)."""
    session.execute(text("TRUNCATE " + ", ".join(STUDY_TABLES) + " CASCADE"))
    session.commit()
    return World(session, study_env["data_dir"], room_cache)


