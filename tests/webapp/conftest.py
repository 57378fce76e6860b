"""Fixtures of the web-app tests: the real service (``server.app:app`` under uvicorn, PostgreSQL,
Redis, a Celery worker), reusing the job-service and study test helpers by import.

* PostgreSQL: database ``test``, schema ``webapp_<pid>`` of its own, dropped at the end.
* Redis: the database of ``LASST_TEST_REDIS_DB`` (flushed at start and end).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
for helper_dir in (HERE.parent / "server", HERE.parent / "study_app"):
    if str(helper_dir) not in sys.path:
        sys.path.insert(0, str(helper_dir))

from lasst_server_testlib import (  # noqa: E402
    PG_BASE, REDIS_URL, TOKEN, Service, Worker, base_env, free_port, pg_url_for_schema,
    stop_proc, wait_http,
)


@pytest.fixture(scope="session")
def webapp_pg_schema():
    import psycopg

    schema = f"webapp_{os.getpid()}"
    dsn = PG_BASE.replace("postgresql+psycopg://", "postgresql://")
    try:
        conn = psycopg.connect(dsn, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as exc:
        pytest.fail(f"PostgreSQL is not reachable at {dsn}: {exc}")
    conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    conn.execute(f'CREATE SCHEMA "{schema}"')
    yield schema
    conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    conn.close()


@pytest.fixture(scope="session")
def webapp_redis():
    import redis

    r = redis.Redis.from_url(REDIS_URL, socket_connect_timeout=3)
    try:
        r.flushdb()
    except redis.exceptions.ConnectionError as exc:
        pytest.fail(f"Redis is not reachable at {REDIS_URL}: {exc}")
    yield REDIS_URL
    r.flushdb()


@pytest.fixture(scope="session")
def webapp_clip(tmp_path_factory):
    from lasst.testing import save_tiny_clip

    return save_tiny_clip(tmp_path_factory.mktemp("clip") / "tiny-clip")


@pytest.fixture(scope="session")
def webapp_service(webapp_pg_schema, webapp_redis, webapp_clip, tmp_path_factory):
    """The service with the web app, on PostgreSQL + Redis, migrated, and one worker."""
    from alembic import command

    from server.core.migrate import alembic_config

    data_dir = tmp_path_factory.mktemp("webapp-data")
    db_url = pg_url_for_schema(webapp_pg_schema)
    command.upgrade(alembic_config(db_url), "head")
    env = base_env(data_dir, webapp_clip, LASST_DATABASE_URL=db_url, LASST_BROKER_URL=webapp_redis,
                   LASST_API_TOKEN=TOKEN, LASST_MAX_UPLOAD_MB="5")
    logs = tmp_path_factory.mktemp("webapp-logs")
    port = free_port()
    api_log = open(logs / "api.log", "ab")
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "server.app:app",
         "--host", "127.0.0.1", "--port", str(port), "--log-level", "info"],
        env=env, cwd=HERE.parents[1], stdout=api_log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    wait_http(url + "/healthz", proc=proc)
    worker = Worker(env, logs / "worker.log").start()
    service = Service(url, TOKEN, data_dir, env, db_url)
    service.logs = logs
    service.worker = worker
    yield service
    service.client.close()
    worker.stop()
    stop_proc(proc)
    api_log.close()


@pytest.fixture(scope="session")
def small_room(tmp_path_factory):
    """A small synthetic ScanNet-layout room (mesh + labels PLY)."""
    from lasst.synthetic import make_room, write_scannet_pair

    room = make_room(seed=5, target_vertices=1500)
    mesh, labels = write_scannet_pair(room, tmp_path_factory.mktemp("room"), "scene0101_00")
    return room, mesh, labels
