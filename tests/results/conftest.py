"""Fixtures of the results tests: the service's app in this process on a PostgreSQL schema of
their own (migrated by Alembic), a data directory, and results of the real scans of
``../shared/scans`` written by other code (``results_fixtures``)."""
from __future__ import annotations

import os
import secrets
import socket
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from results_fixtures import SCANS, TOKEN

PG_BASE = os.environ.get("LASST_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


@pytest.fixture(scope="session")
def scans() -> Path:
    if not SCANS.is_dir():
        pytest.skip(f"the real scans are not at {SCANS} (see ../shared/scans/README.md)")
    return SCANS


@pytest.fixture(scope="session")
def results_env(tmp_path_factory):
    """The service's environment on a fresh schema, migrated to head; dropped afterwards."""
    schema = f"results_{secrets.token_hex(4)}"
    admin = create_engine(PG_BASE, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = f"{PG_BASE}?options=-csearch_path%3D{schema}"
    data_dir = tmp_path_factory.mktemp("results-data")
    env = {"LASST_DATABASE_URL": url, "LASST_DATA_DIR": str(data_dir),
           "LASST_API_TOKEN": TOKEN, "LASST_RECOVER_ON_STARTUP": "false",
           "LASST_BROKER_URL": f"sqla+sqlite:///{data_dir / 'broker.sqlite3'}",
           "LASST_MAX_TEXTURE_MPX": "80"}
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
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    cfg.attributes["configure_logger"] = False
    command.upgrade(cfg, "head")
    yield {**env, "data_dir": data_dir, "url": url}
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    reset_settings_cache()
    dispose_engines()
    with admin.connect() as c:
        c.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
    admin.dispose()


@pytest.fixture
def client(results_env):
    from fastapi.testclient import TestClient

    from server.app import app

    with TestClient(app, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        yield c


@pytest.fixture(scope="session")
def written(scans, tmp_path_factory):
    """Results of the scans written by other code, made once per session."""
    from results_fixtures import write_results

    return write_results(scans, tmp_path_factory.mktemp("made-elsewhere"))


@pytest.fixture
def served(results_env):
    """The app served by uvicorn in a thread of this process; its base URL."""
    import uvicorn

    from server.app import app

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline:
            raise TimeoutError("uvicorn did not start")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=30)


@pytest.fixture
def fresh(results_env):
    """Tables of scenes, results, jobs and studies emptied first: a test that counts what the
    service holds sees only its own rows."""
    engine = create_engine(results_env["url"])
    with engine.begin() as c:
        c.execute(text("TRUNCATE study_choices, study_trials, study_groups, study_participants, "
                       "study_pairs, study_assets, study_comparisons, studies, experiment_jobs, "
                       "experiments, method_results, job_losses, jobs, scenes CASCADE"))
    engine.dispose()
