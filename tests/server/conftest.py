"""Fixtures for the job-service tests: the real PostgreSQL, Redis, uvicorn and Celery worker.

* PostgreSQL: database ``test`` on 127.0.0.1:5432; every test session works in its own schema
  (``lasst_srv_<pid>``), dropped at the end, so no other data is touched.
* Redis: 127.0.0.1:6379 database 5 (``LASST_TEST_REDIS_DB``), flushed at the start and end.
* The API runs as a uvicorn subprocess, workers as ``celery -A worker.app worker`` subprocesses.

Set ``LASST_TEST_PG_URL`` / ``LASST_TEST_REDIS_URL`` to point them elsewhere.
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from lasst_server_testlib import (
    PG_BASE,
    REDIS_URL,
    REPO,
    TOKEN,
    Service,
    Worker,
    base_env,
    pg_url_for_schema,
    start_api,
    stop_proc,
)


@pytest.fixture(scope="session")
def pg_schema():
    """A fresh schema in database `test`, dropped afterwards."""
    import psycopg

    schema = f"lasst_srv_{os.getpid()}"
    dsn = PG_BASE.replace("postgresql+psycopg://", "postgresql://")
    try:
        conn = psycopg.connect(dsn, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as exc:
        pytest.fail(f"PostgreSQL is not reachable at {dsn}: {exc} (start it: pg_ctlcluster 15 main start)")
    conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    conn.execute(f'CREATE SCHEMA "{schema}"')
    yield schema
    conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    conn.close()


@pytest.fixture(scope="session")
def redis_url():
    import redis

    r = redis.Redis.from_url(REDIS_URL, socket_connect_timeout=3)
    try:
        r.flushdb()
    except redis.exceptions.ConnectionError as exc:
        pytest.fail(f"Redis is not reachable at {REDIS_URL}: {exc} (start it: redis-server --daemonize yes)")
    yield REDIS_URL
    r.flushdb()


@pytest.fixture(scope="session")
def service_metadata(tmp_path_factory):
    """The package metadata pip would install from this checkout's pyproject.toml (entry points
    included), in a directory to put before site-packages on PYTHONPATH: `lasst serve` finds the
    service through it even where the shared environment installed an older checkout."""
    out = tmp_path_factory.mktemp("metadata")
    subprocess.run([sys.executable, "-c", "from setuptools import setup; setup()", "-q",
                    "egg_info", "--egg-base", str(out)], cwd=REPO, check=True,
                   capture_output=True, timeout=120)
    return out


@pytest.fixture(scope="session")
def tiny_clip(tmp_path_factory):
    from lasst.testing import save_tiny_clip

    return save_tiny_clip(tmp_path_factory.mktemp("clip") / "tiny-clip")


@pytest.fixture(scope="session")
def pg_service(pg_schema, redis_url, tiny_clip, tmp_path_factory):
    """The API on PostgreSQL + Redis, migrated with Alembic; no worker (tests start their own)."""
    from alembic import command

    from server.core.migrate import alembic_config

    data_dir = tmp_path_factory.mktemp("data")
    db_url = pg_url_for_schema(pg_schema)
    command.upgrade(alembic_config(db_url), "head")
    env = base_env(data_dir, tiny_clip, LASST_DATABASE_URL=db_url, LASST_BROKER_URL=redis_url,
                   LASST_API_TOKEN=TOKEN, LASST_MAX_UPLOAD_MB="1", LASST_MAX_JOB_MEMORY_MB="4096")
    logs = tmp_path_factory.mktemp("logs")
    proc, url = start_api(env, logs / "api.log")
    service = Service(url, TOKEN, data_dir, env, db_url)
    service.logs = logs
    yield service
    service.client.close()
    stop_proc(proc)


@pytest.fixture()
def worker_factory(pg_service, tmp_path):
    workers: list[Worker] = []

    def make() -> Worker:
        w = Worker(pg_service.env, tmp_path / f"worker{len(workers)}.log").start()
        workers.append(w)
        return w

    yield make
    for w in workers:
        w.stop()


@pytest.fixture(scope="session")
def room():
    from lasst.synthetic import make_room

    return make_room(seed=3, target_vertices=1500)


@pytest.fixture(scope="session")
def scannet_pair(room, tmp_path_factory):
    from lasst.synthetic import write_scannet_pair

    return write_scannet_pair(room, tmp_path_factory.mktemp("scannet"), "scene0001_00")


@pytest.fixture(scope="session")
def sqlite_service(tiny_clip, tmp_path_factory):
    """The API on SQLite with the SQLite broker (the embedded deployment), migrated with Alembic."""
    from alembic import command

    from server.core.migrate import alembic_config

    data_dir = tmp_path_factory.mktemp("sqlite-data")
    db_url = f"sqlite:///{data_dir / 'lasst.sqlite3'}"
    command.upgrade(alembic_config(db_url), "head")
    env = base_env(data_dir, tiny_clip, LASST_DATABASE_URL=db_url,
                   LASST_BROKER_URL=f"sqla+sqlite:///{data_dir / 'broker.sqlite3'}",
                   LASST_API_TOKEN=TOKEN, LASST_MAX_UPLOAD_MB="1", LASST_MAX_JOB_MEMORY_MB="4096")
    logs = tmp_path_factory.mktemp("sqlite-logs")
    proc, url = start_api(env, logs / "api.log")
    service = Service(url, TOKEN, data_dir, env, db_url)
    service.logs = logs
    yield service
    service.client.close()
    stop_proc(proc)


@pytest.fixture(params=["postgresql", "sqlite"])
def any_service(request):
    """Each test that takes it runs twice: on PostgreSQL + Redis and on SQLite."""
    return request.getfixturevalue("pg_service" if request.param == "postgresql" else "sqlite_service")


@pytest.fixture()
def any_worker(any_service, tmp_path):
    """A factory of workers for ``any_service``'s database and broker."""
    workers: list[Worker] = []

    def make(**env: str) -> Worker:
        w = Worker({**any_service.env, **env}, tmp_path / f"worker{len(workers)}.log").start()
        workers.append(w)
        return w

    yield make
    for w in workers:
        w.stop()
