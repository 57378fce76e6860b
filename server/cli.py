"""``lasst serve`` and ``lasst worker``.

``lasst serve`` is the embedded default: SQLite and a SQLite-backed Celery broker in the data
directory, the API in this process and one real Celery worker in a child process (restarted if it
dies) executing the same task code as a deployment's workers. ``lasst worker`` starts a worker
against whatever ``LASST_DATABASE_URL`` / ``LASST_BROKER_URL`` / ``LASST_DATA_DIR`` name.

``lasst serve`` / ``lasst worker`` find :func:`serve_main` and :func:`worker_main` through the
``lasst.commands`` entry points this package registers (``pyproject.toml``); ``python -m
server.cli serve|worker ...`` works as well.
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from server.core.migrate import REPO_ROOT, upgrade_database
from server.jobs import lifecycle
from server.jobs.workers import purge as purge_queue, worker_name

log = logging.getLogger("lasst.serve")


def _parser(prog: str, description: str, data_dir_help: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--data-dir", default=None, help=data_dir_help)
    return p


def _settings(command: str, data_dir: str | None, log_level: str):
    """The service's settings for this process (``--data-dir`` wins), its directories made."""
    from server.core.settings import get_settings, reset_settings_cache

    if data_dir:
        os.environ["LASST_DATA_DIR"] = str(Path(data_dir).expanduser().resolve())
    reset_settings_cache()
    try:
        settings = get_settings()
        settings.storage.ensure_dirs()
    except Exception as exc:  # noqa: BLE001 - pydantic's message names the bad variable
        raise SystemExit(f"lasst {command}: bad configuration: {exc}") from None
    logging.basicConfig(level=log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return settings


# --- worker ------------------------------------------------------------------------------------
def _worker_parser() -> argparse.ArgumentParser:
    p = _parser("lasst worker",
                "Start a job worker (Celery) on this machine against the configured database, "
                "broker and storage (LASST_DATABASE_URL, LASST_BROKER_URL, LASST_DATA_DIR). Any "
                "further arguments are passed to `celery worker`.",
                "shared storage directory (sets LASST_DATA_DIR)")
    p.add_argument("--pool", default="prefork", choices=("prefork", "solo", "threads"),
                   help="Celery pool; prefork enforces the hard time limit (default: prefork)")
    p.add_argument("--concurrency", type=int, default=1,
                   help="jobs at once on this worker (default 1: one job per device)")
    p.add_argument("--loglevel", default="INFO")
    p.add_argument("--hostname", default=None, help="Celery node name (default lasst@<host>.<pid>)")
    p.add_argument("--device", default=None, help="torch device for jobs (sets LASST_DEVICE)")
    return p


def worker_main(argv: list[str] | None = None) -> int:
    args, passthrough = _worker_parser().parse_known_args(argv)
    if args.device:
        os.environ["LASST_DEVICE"] = args.device
    if args.concurrency < 1:
        raise SystemExit("lasst worker: --concurrency must be at least 1")
    _settings("worker", args.data_dir, args.loglevel)
    from server.jobs.workers import QUEUE
    from worker.app import celery_app

    hostname = args.hostname or f"lasst@{socket.gethostname()}.{os.getpid()}"
    celery_argv = [
        "worker",
        f"--pool={args.pool}",
        f"--concurrency={args.concurrency}",
        f"--loglevel={args.loglevel}",
        f"--queues={QUEUE}",
        f"--hostname={hostname}",
        "--without-gossip",
        "--without-mingle",
        *passthrough,
    ]
    celery_app.worker_main(celery_argv)
    return 0


# --- serve -------------------------------------------------------------------------------------
def _serve_parser() -> argparse.ArgumentParser:
    p = _parser("lasst serve",
                "Run the job service on this machine with no outside service: SQLite and the "
                "data directory for storage, a Celery worker in a child process. Prints the URL "
                "and the API token (LASST_API_TOKEN, or generated and saved in the data "
                "directory).",
                "default: $LASST_DATA_DIR or ./.lasst-data")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--no-worker", action="store_true",
                   help="serve the API only (workers started elsewhere with `lasst worker`)")
    p.add_argument("--worker-pool", default="solo", choices=("prefork", "solo"),
                   help="pool of the embedded worker (default solo)")
    p.add_argument("--log-level", default="info",
                   help="info (default), debug (adds one access line per HTTP request), warning")
    p.add_argument("--access-log", action="store_true",
                   help="log every HTTP request (on by default only with --log-level debug)")
    return p


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def requeue_dead_local_jobs() -> None:
    """Running jobs owned by a process of this host that no longer exists go back to queued."""
    from sqlalchemy import select

    from server.core.db import session_scope
    from server.core.models import Job
    from server.core.settings import get_settings

    host = socket.gethostname()
    with session_scope() as session:
        workers = set(session.scalars(select(Job.worker).where(Job.status == "running")))
        for w in workers:
            if not w or ":" not in w:
                continue
            h, _, pid = w.rpartition(":")
            if h == host and pid.isdigit() and not _pid_alive(int(pid)):
                lifecycle.recover(session, get_settings(), worker=w, resend="none")


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: the worker child gets SIGTERM when `lasst serve` dies, even by SIGKILL."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class WorkerSupervisor:
    """Keeps one worker child process alive; on its death, its running jobs are queued again."""

    def __init__(self, env: dict[str, str], pool: str, loglevel: str = "INFO") -> None:
        self.env = env
        self.pool = pool
        self.loglevel = loglevel
        self.proc: subprocess.Popen | None = None
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="lasst-worker-supervisor", daemon=True)

    def _spawn(self) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "server.cli", "worker", f"--pool={self.pool}", "--concurrency=1",
               f"--loglevel={self.loglevel}"]
        preexec = _die_with_parent if sys.platform.startswith("linux") else None
        # Its own session: Ctrl-C on the terminal reaches `lasst serve` alone, which then stops
        # the worker (the worker would otherwise stop by itself and look like a crash).
        return subprocess.Popen(cmd, env=self.env, cwd=str(REPO_ROOT), preexec_fn=preexec,
                                start_new_session=True)

    def start(self) -> None:
        self.proc = self._spawn()
        self._thread.start()

    def _loop(self) -> None:
        backoff = 1.0
        while not self._stopping.is_set():
            proc = self.proc
            started = time.monotonic()
            code = proc.wait()
            if self._stopping.is_set():
                return
            print(f"lasst serve: the worker (pid {proc.pid}) exited with code {code}; restarting it",
                  file=sys.stderr, flush=True)
            self._requeue(proc.pid)
            backoff = 1.0 if time.monotonic() - started > 60 else min(backoff * 2, 30.0)
            if self._stopping.wait(backoff):
                return
            self.proc = self._spawn()

    @staticmethod
    def _requeue(pid: int, resend: str = "queued") -> None:
        """The dead worker's running jobs back to queued; by default every queued job is sent
        again, as the dead worker may have taken a message it never claimed."""
        from server.core.db import session_scope
        from server.core.settings import get_settings

        try:
            with session_scope() as session:
                lifecycle.recover(session, get_settings(), worker=worker_name(pid),
                                  resend=resend)
        except Exception as exc:  # noqa: BLE001
            print(f"lasst serve: could not requeue the worker's jobs: {exc}", file=sys.stderr)

    def stop(self, grace_s: float = 10.0) -> None:
        self._stopping.set()
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        # A second Ctrl-C while the worker finishes: stop it at once.
        previous = {sig: signal.signal(sig, lambda *_: proc.kill())
                    for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        # A job interrupted by the shutdown runs again on the next start.
        self._requeue(proc.pid, resend="none")


def _lock_data_dir(data_dir: Path):
    """One `lasst serve` per data directory (a second one would run a second embedded worker)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return None
    fh = open(data_dir / "serve.lock", "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise SystemExit(f"lasst serve: another `lasst serve` is already using {data_dir}") from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    return fh


_held_lock = None


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def serve_main(argv: list[str] | None = None) -> int:
    """Runs until Ctrl-C (SIGINT) or SIGTERM, then stops the worker and exits with status 0."""
    args = _serve_parser().parse_args(argv)
    # SIGTERM (docker stop, systemd) ends like Ctrl-C; uvicorn re-raises the signal that stopped
    # it once it is done, which lands here as KeyboardInterrupt as well.
    signal.signal(signal.SIGTERM, _interrupt)
    running: list[WorkerSupervisor] = []
    try:
        _serve(args, running)
    except KeyboardInterrupt:
        pass
    finally:
        for supervisor in running:
            supervisor.stop()
    print("lasst serve: stopped", flush=True)
    return 0


def _serve(args: argparse.Namespace, running: list[WorkerSupervisor]) -> None:
    settings = _settings("serve", args.data_dir, args.log_level)
    os.environ["LASST_DATA_DIR"] = str(settings.data_dir)

    global _held_lock
    _held_lock = _lock_data_dir(settings.data_dir)  # held until the process exits
    upgrade_database(settings.resolved_database_url)
    token = settings.resolve_api_token(create=True)
    requeue_dead_local_jobs()

    if not args.no_worker:
        if settings.resolved_broker_url.startswith("sqla+"):
            # Messages of a previous run are re-sent by the startup recovery from the jobs table.
            try:
                purge_queue()
            except Exception as exc:  # noqa: BLE001
                log.warning("could not purge the embedded broker: %s", exc)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH")]))
        supervisor = WorkerSupervisor(env, args.worker_pool, args.log_level.upper())
        running.append(supervisor)
        supervisor.start()

    import uvicorn

    shown_host = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    url = f"http://{shown_host}:{args.port}"
    print(f"lasst serve: open the web app: {url}/app/", flush=True)
    print(f"lasst serve: {url}  (API docs: {url}/docs)", flush=True)
    print(f"lasst serve: API token: {token}", flush=True)
    if settings.api_token:
        print("lasst serve: token from LASST_API_TOKEN", flush=True)
    else:
        print(f"lasst serve: token file: {settings.storage.token_file.resolve()}", flush=True)
    print(f"lasst serve: data directory: {settings.data_dir.resolve()}", flush=True)
    if settings.storage.kind != "file":
        print(f"lasst serve: scenes and results stored in {settings.storage.describe()}", flush=True)
    if args.no_worker:
        print("lasst serve: no embedded worker; start workers with `lasst worker`", flush=True)
    print("lasst serve: press Ctrl-C to stop", flush=True)
    level = args.log_level.lower()
    config = uvicorn.Config("server.app:app", host=args.host, port=args.port, log_level=level,
                            access_log=args.access_log or level in ("debug", "trace"))
    uvicorn.Server(config).run()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("serve", "worker"):
        print("usage: python -m server.cli serve|worker [options]", file=sys.stderr)
        return 2
    if argv[0] == "serve":
        return serve_main(argv[1:])
    return worker_main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
