"""Fixtures for the job-service tests: the real PostgreSQL, Redis, uvicorn and Celery worker.

* PostgreSQL: database ``test`` on 127.0.0.1:5432; every test session works in its own schema
  (``lasst_srv_<pid>``), dropped at the end, so no other data is touched.
* Redis: 127.0.0.1:6379 database 5 (``LASST_TEST_REDIS_DB``), flushed at the start and end.
* The API runs as a uvicorn subprocess, workers as ``celery -A worker.app worker`` subprocesses.

Set ``LASST_TEST_PG_URL`` / ``LASST_TEST_REDIS_URL`` to point them elsewhere.
"""
from __future__ import annotations

import subprocess
import sys

import pytest

from lasst_server_testlib import (
    REPO,
    flushed_redis,
    fresh_pg_schema,
    migrated_api,
    pg_url_for_schema,
    worker_factory_for,
)


@pytest.fixture(scope="session")
def pg_schema():
    """A fresh schema in database `test`, dropped afterwards."""
    with fresh_pg_schema("lasst_srv") as schema:
        yield schema


@pytest.fixture(scope="session")
def redis_url():
    with flushed_redis() as url:
        yield url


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
    with migrated_api(tmp_path_factory.mktemp("data"), tiny_clip, pg_url_for_schema(pg_schema),
                      redis_url, tmp_path_factory.mktemp("logs"), LASST_MAX_UPLOAD_MB="1",
                      LASST_MAX_JOB_MEMORY_MB="4096") as service:
        yield service


@pytest.fixture()
def worker_factory(pg_service, tmp_path):
    with worker_factory_for(pg_service, tmp_path) as make:
        yield make


@pytest.fixture(scope="session")
def room():
    from lasst.testing.synthetic import make_room

    return make_room(seed=3, target_vertices=1500)


@pytest.fixture(scope="session")
def scannet_pair(room, tmp_path_factory):
    from lasst.testing.synthetic import write_scannet_pair

    return write_scannet_pair(room, tmp_path_factory.mktemp("scannet"), "scene0001_00")


@pytest.fixture(scope="session")
def sqlite_service(tiny_clip, tmp_path_factory):
    """The API on SQLite with the SQLite broker (the embedded deployment), migrated with Alembic."""
    data_dir = tmp_path_factory.mktemp("sqlite-data")
    with migrated_api(data_dir, tiny_clip, f"sqlite:///{data_dir / 'lasst.sqlite3'}",
                      f"sqla+sqlite:///{data_dir / 'broker.sqlite3'}",
                      tmp_path_factory.mktemp("sqlite-logs"), LASST_MAX_UPLOAD_MB="1",
                      LASST_MAX_JOB_MEMORY_MB="4096") as service:
        yield service


@pytest.fixture(params=["postgresql", "sqlite"])
def any_service(request):
    """Each test that takes it runs twice: on PostgreSQL + Redis and on SQLite."""
    return request.getfixturevalue("pg_service" if request.param == "postgresql" else "sqlite_service")


@pytest.fixture()
def any_worker(any_service, tmp_path):
    """A factory of workers for ``any_service``'s database and broker."""
    with worker_factory_for(any_service, tmp_path) as make:
        yield make
