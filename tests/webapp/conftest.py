"""Fixtures of the web-app tests: the real service (``server.app:app`` under uvicorn, PostgreSQL,
Redis, a Celery worker), reusing the job-service and study test helpers by import.

* PostgreSQL: database ``test``, schema ``webapp_<pid>`` of its own, dropped at the end.
* Redis: the database of ``LASST_TEST_REDIS_DB`` (flushed at start and end).
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
for helper_dir in (HERE.parent / "server", HERE.parent / "study_app"):
    if str(helper_dir) not in sys.path:
        sys.path.insert(0, str(helper_dir))

from lasst_server_testlib import (  # noqa: E402
    Worker, flushed_redis, fresh_pg_schema, migrated_api, pg_url_for_schema,
)


@pytest.fixture(scope="session")
def webapp_pg_schema():
    with fresh_pg_schema("webapp") as schema:
        yield schema


@pytest.fixture(scope="session")
def webapp_redis():
    with flushed_redis() as url:
        yield url


@pytest.fixture(scope="session")
def webapp_clip(tmp_path_factory):
    from lasst.testing import save_tiny_clip

    return save_tiny_clip(tmp_path_factory.mktemp("clip") / "tiny-clip")


@pytest.fixture(scope="session")
def webapp_service(webapp_pg_schema, webapp_redis, webapp_clip, tmp_path_factory):
    """The service with the web app, on PostgreSQL + Redis, migrated, and one worker; the API
    logs at ``info`` so that the tests can read its access log."""
    logs = tmp_path_factory.mktemp("webapp-logs")
    with migrated_api(tmp_path_factory.mktemp("webapp-data"), webapp_clip,
                      pg_url_for_schema(webapp_pg_schema), webapp_redis, logs, log_level="info",
                      LASST_MAX_UPLOAD_MB="5") as service:
        service.worker = Worker(service.env, logs / "worker.log").start()
        try:
            yield service
        finally:
            service.worker.stop()


@pytest.fixture(scope="session")
def small_room(tmp_path_factory):
    """A small synthetic ScanNet-layout room (mesh + labels PLY)."""
    from lasst.testing.synthetic import make_room, write_scannet_pair

    room = make_room(seed=5, target_vertices=1500)
    mesh, labels = write_scannet_pair(room, tmp_path_factory.mktemp("room"), "scene0101_00")
    return room, mesh, labels
