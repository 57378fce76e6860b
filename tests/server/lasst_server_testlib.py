"""Helpers for the job-service tests (imported by conftest.py and the tests): the real PostgreSQL, Redis, uvicorn and Celery worker.

* PostgreSQL: database ``test`` on 127.0.0.1:5432; every test session works in its own schema
  (``lasst_srv_<pid>``), dropped at the end, so no other data is touched.
* Redis: 127.0.0.1:6379 database 5 (``LASST_TEST_REDIS_DB``), flushed at the start and end.
* The API runs as a uvicorn subprocess, workers as ``celery -A worker.app worker`` subprocesses.

Set ``LASST_TEST_PG_URL`` / ``LASST_TEST_REDIS_URL`` to point them elsewhere.
"""
from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[2]
PG_BASE = os.environ.get("LASST_TEST_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
REDIS_DB = int(os.environ.get("LASST_TEST_REDIS_DB", "5"))
REDIS_URL = os.environ.get("LASST_TEST_REDIS_URL", f"redis://127.0.0.1:6379/{REDIS_DB}")
TOKEN = "test-token-0123456789"

#: Job options that keep a run to a fraction of a second per iteration on a CPU.
FAST_OPTIONS = {"image_size": 64, "max_views": 6, "min_views": 3, "search_candidates": 30,
                "score_views": 3}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pg_url_for_schema(schema: str) -> str:
    return f"{PG_BASE}?options=-csearch_path%3D{schema}"


def base_env(data_dir: Path, clip_dir: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LASST_")}
    env.update(
        LASST_DATA_DIR=str(data_dir),
        LASST_CLIP_MODEL=str(clip_dir),
        LASST_DEVICE="cpu",
        LASST_THREADS="1",
        LASST_PROGRESS_INTERVAL_S="0.2",
        LASST_HEARTBEAT_STALE_S="3",
        LASST_REAPER_INTERVAL_S="1",
        HF_HUB_OFFLINE="1",
        TRANSFORMERS_OFFLINE="1",
        PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
        PYTHONUNBUFFERED="1",
    )
    env.update(extra)
    return env


def cli_env(clip_dir: Path, metadata_dir: Path, threads: str = "1") -> dict[str, str]:
    """The environment of a ``lasst`` command (``serve``, ``experiment``) under test: the tiny
    CLIP, the CPU, ``threads`` threads, offline, and ``metadata_dir`` (the checkout's entry
    points) before site-packages."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("LASST_")}
    env.update(LASST_CLIP_MODEL=str(clip_dir), LASST_DEVICE="cpu", LASST_THREADS=threads,
               LASST_PROGRESS_INTERVAL_S="0.2", HF_HUB_OFFLINE="1", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), str(metadata_dir),
                                                        os.environ.get("PYTHONPATH")])))
    return env


def wait_healthy(client: httpx.Client, proc: subprocess.Popen, deadline: float,
                 output: Callable[[], str]) -> None:
    """Poll ``/healthz`` through ``client`` until it answers 200; fail with ``output()`` when
    ``proc`` exits first or ``deadline`` (``time.monotonic``) passes."""
    while True:
        try:
            if client.get("/healthz").status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"lasst serve is not healthy (exit {proc.poll()}):\n{output()}")
        time.sleep(0.2)


def wait_http(url: str, timeout: float = 60.0, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before {url} answered")
        try:
            httpx.get(url, timeout=2)
            return
        except httpx.HTTPError:
            time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


class Worker:
    """A `celery -A worker.app worker --pool=solo --concurrency=1` subprocess."""

    def __init__(self, env: dict[str, str], log_path: Path) -> None:
        self.env = env
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None

    def start(self) -> "Worker":
        with open(self.log_path, "ab") as log:  # the child keeps its own descriptor
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "celery", "-A", "worker.app", "worker", "--pool=solo",
                 "--concurrency=1", "--queues=lasst", "--without-gossip", "--without-mingle",
                 "--loglevel=INFO", f"--hostname=test-{time.monotonic_ns()}@%h"],
                env=self.env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
            )
        return self

    def kill(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc:
            stop_proc(self.proc)


class Service:
    """A running API (uvicorn subprocess) and its storage."""

    def __init__(self, base_url: str, token: str, data_dir: Path, env: dict[str, str], db_url: str):
        self.base_url = base_url
        self.token = token
        self.data_dir = data_dir
        self.env = env
        self.db_url = db_url
        self.client = httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {token}"},
                                   timeout=30)

    def count_rows(self, table: str) -> int:
        import sqlalchemy as sa

        engine = sa.create_engine(self.db_url)
        try:
            with engine.connect() as conn:
                return int(conn.execute(sa.text(f"SELECT count(*) FROM {table}")).scalar())
        finally:
            engine.dispose()

    def stored_files(self) -> list[Path]:
        out = []
        for sub in ("scenes", "uploads"):
            d = self.data_dir / sub
            if d.exists():
                out.extend(p for p in d.rglob("*"))
        return out

    def upload_scene(self, mesh: Path, labels: Path | None = None, dataset: str = "scannet",
                     predicted: Path | None = None, same_bytes: bool = False) -> httpx.Response:
        """``POST /scenes``. Scenes are content-addressed and tests share room files, so each
        call sends a copy of the mesh of its own (one more header comment), a new scene as each
        test expects, unless ``same_bytes``."""
        data = mesh.read_bytes() if same_bytes else distinct_copy(mesh.read_bytes())
        files = {"mesh": (mesh.name, data, "application/octet-stream")}
        if labels is not None:
            files["labels"] = (labels.name, labels.read_bytes(), "application/octet-stream")
        if predicted is not None:
            files["predicted_labels"] = (predicted.name, predicted.read_bytes(), "text/plain")
        return self.client.post("/scenes", files=files, data={"dataset": dataset})

    def post_job(self, scene_id: str, prompts: dict[str, str], iterations: int = 4,
                 headers: dict | None = None, **kw) -> httpx.Response:
        body = {"scene_id": scene_id, "prompts": prompts, "iterations": iterations, "seed": 1,
                "options": dict(FAST_OPTIONS)}
        body.update(kw)
        return self.client.post("/jobs", json=body, headers=headers or {})

    def wait_job(self, job_id: str, until, timeout: float = 90.0) -> dict:
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            r = self.client.get(f"/jobs/{job_id}")
            r.raise_for_status()
            last = r.json()
            if until(last):
                return last
            time.sleep(0.1)
        raise TimeoutError(f"job {job_id} did not reach the expected state; last: {last}")

    def wait_status(self, job_id: str, statuses: tuple[str, ...] = ("succeeded",),
                    timeout: float = 90.0) -> dict:
        final = ("succeeded", "failed", "cancelled")
        job = self.wait_job(job_id, lambda j: j["status"] in statuses or j["status"] in final, timeout)
        assert job["status"] in statuses, job
        return job


_copies = itertools.count()


def distinct_copy(mesh: bytes) -> bytes:
    """The same PLY or OBJ mesh in other bytes: a comment naming this process and a counter."""
    tag = f"test upload {os.getpid()}-{next(_copies)}"
    if mesh.startswith(b"ply"):
        first, _, rest = mesh.partition(b"\n")
        return first + b"\n" + f"comment {tag}\n".encode() + rest
    if mesh.startswith(b"glTF"):
        raise ValueError("distinct_copy cannot rewrite a GLB; upload it with same_bytes=True")
    return f"# {tag}\n".encode() + mesh


def start_api(env: dict[str, str], log_path: Path,
              log_level: str = "warning") -> tuple[subprocess.Popen, str]:
    """``uvicorn server.app:app`` on a free port, logging to ``log_path``; answers /healthz."""
    port = free_port()
    with open(log_path, "ab") as log:  # the child keeps its own descriptor
        proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "server.app:app", "--host", "127.0.0.1", "--port",
             str(port), "--log-level", log_level],
            env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
        )
    url = f"http://127.0.0.1:{port}"
    wait_http(url + "/healthz", proc=proc)
    return proc, url


@contextmanager
def migrated_api(data_dir: Path, clip_dir: Path, db_url: str, broker_url: str, logs: Path,
                 log_level: str = "warning", **extra_env: str) -> Iterator[Service]:
    """The API on ``db_url`` (migrated to head by Alembic) and ``broker_url``, with the test
    token, its log in ``logs/api.log``; stopped on exit."""
    from alembic import command

    from server.core.migrate import alembic_config

    command.upgrade(alembic_config(db_url), "head")
    env = base_env(data_dir, clip_dir, LASST_DATABASE_URL=db_url, LASST_BROKER_URL=broker_url,
                   LASST_API_TOKEN=TOKEN, **extra_env)
    proc, url = start_api(env, logs / "api.log", log_level)
    service = Service(url, TOKEN, data_dir, env, db_url)
    service.logs = logs
    service.pid = proc.pid
    try:
        yield service
    finally:
        service.client.close()
        stop_proc(proc)


@contextmanager
def fresh_pg_schema(prefix: str) -> Iterator[str]:
    """A new schema ``<prefix>_<pid>`` in the test database, dropped on exit; a clear failure
    when PostgreSQL is down."""
    import psycopg
    import pytest

    schema = f"{prefix}_{os.getpid()}"
    dsn = PG_BASE.replace("postgresql+psycopg://", "postgresql://")
    try:
        conn = psycopg.connect(dsn, autocommit=True, connect_timeout=5)
    except psycopg.OperationalError as exc:
        pytest.fail(f"PostgreSQL is not reachable at {dsn}: {exc} "
                    "(start it: pg_ctlcluster 15 main start)")
    try:
        conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
        conn.execute(f'CREATE SCHEMA "{schema}"')
        yield schema
        conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')
    finally:
        conn.close()


@contextmanager
def flushed_redis() -> Iterator[str]:
    """``REDIS_URL``, its database flushed on entry and on exit; a clear failure when Redis is
    down."""
    import pytest
    import redis

    r = redis.Redis.from_url(REDIS_URL, socket_connect_timeout=3)
    try:
        r.flushdb()
    except redis.exceptions.ConnectionError as exc:
        pytest.fail(f"Redis is not reachable at {REDIS_URL}: {exc} "
                    "(start it: redis-server --daemonize yes)")
    yield REDIS_URL
    r.flushdb()


@contextmanager
def worker_factory_for(service: Service, log_dir: Path) -> Iterator[Callable[..., Worker]]:
    """``make(**env)`` starts a worker on ``service``'s database and broker (``env`` added to
    its environment); every worker made is stopped on exit."""
    workers: list[Worker] = []

    def make(**env: str) -> Worker:
        w = Worker({**service.env, **env}, log_dir / f"worker{len(workers)}.log").start()
        workers.append(w)
        return w

    try:
        yield make
    finally:
        for w in workers:
            w.stop()


def stop_proc(proc: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 15) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def u8(colors: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(colors, dtype=np.float64) * 255).astype(np.int64)


def wait_health(service, until, timeout: float = 90.0) -> dict:
    """The ``/healthz`` answer once ``until(answer)`` holds; TimeoutError after ``timeout``."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = service.client.get("/healthz").json()
        if until(last):
            return last
        time.sleep(0.3)
    raise TimeoutError(f"/healthz did not reach the expected state; last: {last}")
