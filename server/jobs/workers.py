"""The workers and the queue they take jobs from.

The queue's contract: one task, ``lasst.run_job(job_id)``; every other input comes from the
database. Delivery is at-least-once (late acknowledgement, prefetch 1, a Redis visibility timeout
above the hard time limit); the task's conditional claim in the jobs table makes a duplicate
delivery a no-op. Sending needs no worker code: the sender is a Celery app with the same
configuration and no tasks; ``worker.app`` builds the consuming app from the same
``make_celery``.

A worker process: how it signs its jobs, its heartbeat row with the state of its CLIP model,
the model loaded once per process, and the advice a client or a job gets when it cannot be.

``/healthz`` shows the rows; ``POST /jobs`` refuses jobs when every live worker failed to load
its model (``model_unready``).
"""
from __future__ import annotations

import datetime as dt
import logging
import os
import socket
import threading
import time
from typing import Any

from celery import Celery
from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from server.core.db import session_scope, utcnow
from server.core.models import WorkerProcess
from server.core.settings import Settings, get_settings

log = logging.getLogger("lasst.worker")

TASK_NAME = "lasst.run_job"
QUEUE = "lasst"


def make_celery(include: tuple[str, ...] = ()) -> Celery:
    settings = get_settings()
    broker = settings.resolved_broker_url
    app = Celery("lasst", broker=broker, include=list(include))
    is_sqla = broker.startswith("sqla+")
    transport_options: dict = {
        "visibility_timeout": settings.resolved_visibility_timeout_s,
        "socket_connect_timeout": 5,
    }
    if is_sqla:
        # kombu hands these to create_engine(): wait on SQLite's lock instead of failing.
        transport_options = {"connect_args": {"timeout": 30}}
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_ignore_result=True,
        task_store_errors_even_if_ignored=False,
        result_backend=None,
        task_default_queue=QUEUE,
        task_routes={TASK_NAME: {"queue": QUEUE}},
        task_serializer="json",
        accept_content=["json"],
        task_soft_time_limit=settings.soft_time_limit_s,
        task_time_limit=settings.job_time_limit_s,
        broker_transport_options=transport_options,
        broker_connection_retry_on_startup=True,
        broker_connection_timeout=5,
        task_publish_retry=True,
        task_publish_retry_policy={
            "max_retries": 3,
            "interval_start": 0,
            "interval_step": 0.5,
            "interval_max": 1,
        },
        worker_send_task_events=False,
        worker_hijack_root_logger=False,
        # The SQLAlchemy transport has no fan-out exchanges: no remote control there.
        worker_enable_remote_control=not is_sqla,
        worker_cancel_long_running_tasks_on_connection_loss=False,
    )
    return app


_senders_lock = threading.Lock()
_senders: dict[str, Celery] = {}


def _sender() -> Celery:
    broker = get_settings().resolved_broker_url
    with _senders_lock:
        app = _senders.get(broker)
        if app is None:
            app = _senders[broker] = make_celery()
        return app


def send_job(job_id: str) -> None:
    """Put one message for ``job_id`` on the queue; raises when the broker is unreachable."""
    _sender().send_task(TASK_NAME, args=[job_id], queue=QUEUE)


def check_broker(timeout_s: float = 3) -> None:
    """Raises when the broker cannot be reached."""
    with _sender().connection_for_write() as conn:
        conn.ensure_connection(max_retries=0, timeout=timeout_s)


def waiting_count() -> int | None:
    """How many messages the broker holds in the job queue (0 when it lost the queue itself,
    as a restarted Redis without persistence has); None when it cannot be asked."""
    from kombu.exceptions import ChannelError

    app = _sender()
    try:
        with app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=0, timeout=3)
            try:
                return int(conn.default_channel.queue_declare(queue=QUEUE, passive=True)
                           .message_count)
            except ChannelError:
                return 0
    except Exception:  # noqa: BLE001 - an unreachable broker: nothing can be sent either
        return None


def purge() -> None:
    """Drop every waiting message (the embedded broker, before the jobs table re-sends them)."""
    app = _sender()
    with app.connection_for_write() as conn:
        app.amqp.TaskConsumer(conn).purge()



def worker_name(pid: int | None = None) -> str:
    """How a worker process signs the jobs it owns: ``<host>:<pid>``."""
    return f"{socket.gethostname()}:{pid if pid is not None else os.getpid()}"


def model_help(model: str) -> str:
    """How an operator of the service provides the CLIP model (the service's variables)."""
    return (f"provide the CLIP model '{model}' to the workers: set LASST_CLIP_MODEL to a local "
            "directory saved with CLIPModel.save_pretrained (and its tokenizer), or to a hub id "
            "already in the Hugging Face cache at HF_HOME, then restart the workers")


def model_unavailable(model: str, reason: str | None = None) -> str:
    """The one sentence a job or a client gets when the model cannot be loaded; ``reason`` is
    the cause in the service's terms (lasst's own message names the CLI's flag)."""
    why = f" ({reason[:300]})" if reason else ""
    return f"the CLIP model '{model}' cannot be loaded{why}; {model_help(model)}"


#: The cause of a ``lasst.clip.ModelUnavailableError``, without lasst's advice for CLI users.
MODEL_NOT_FOUND = ("not a local model directory, not in the Hugging Face cache, and the hub is "
                   "not reachable")


def report_worker(session: Session, name: str, clip_model: str, status: str,
                  error: str | None = None) -> None:
    """A worker's heartbeat with its model's state (``loading``, ``loaded``, ``failed``)."""
    now = utcnow()
    values = {"clip_model": clip_model[:1024], "model_status": status,
              "model_error": error[:2000] if error else None, "heartbeat_at": now}
    res = session.execute(update(WorkerProcess).where(WorkerProcess.name == name).values(**values))
    if res.rowcount == 0:
        session.add(WorkerProcess(name=name, started_at=now, **values))
    session.commit()


def forget_worker(session: Session, name: str) -> None:
    """A worker that stops cleanly removes its row."""
    session.execute(delete(WorkerProcess).where(WorkerProcess.name == name))
    session.commit()


def live_workers(session: Session, settings: Settings) -> list[WorkerProcess]:
    """Workers whose heartbeat is younger than ``heartbeat_stale_s``."""
    cutoff = utcnow() - dt.timedelta(seconds=settings.heartbeat_stale_s)
    return list(session.scalars(select(WorkerProcess).where(WorkerProcess.heartbeat_at >= cutoff)
                                .order_by(WorkerProcess.name)))


def model_unready(workers: list[WorkerProcess], model: str) -> str | None:
    """Why no job can run now (every live worker failed to load its model), else None.

    No live worker at all is not a refusal: the job waits in the queue for one to start.
    """
    if not workers or any(w.model_status != "failed" for w in workers):
        return None
    return workers[0].model_error or model_unavailable(workers[0].clip_model or model)


_clip_cache: dict[tuple[str, str, str], Any] = {}
_clip_lock = threading.Lock()


def get_clip(model: str, device: str, precision: str):
    """CLIP stays loaded between jobs of one worker process (loading costs seconds)."""
    from lasst.clip import load_clip

    key = (model, device, precision)
    with _clip_lock:
        clip = _clip_cache.get(key)
        if clip is None:
            _clip_cache.clear()
            try:
                from transformers.utils import logging as hf_logging

                hf_logging.disable_progress_bar()
            except ImportError:  # pragma: no cover - lasst.clip names the missing package
                pass
            started = time.monotonic()
            clip = load_clip(model, device, precision)
            _clip_cache[key] = clip
            log.info("CLIP model %s loaded on %s in %.1f s", model, device,
                     time.monotonic() - started)
        return clip


class ModelReporter(threading.Thread):
    """Loads CLIP before the first job and reports, in this process's heartbeat row, which model
    it loaded or why it could not (``/healthz`` shows it; ``POST /jobs`` refuses jobs when no
    live worker has the model)."""

    def __init__(self) -> None:
        super().__init__(name="lasst-model", daemon=True)
        self.settings = get_settings()
        self.name_ = worker_name()
        self.status, self.error = "loading", None
        self._halt = threading.Event()

    def beat(self) -> None:
        try:
            with session_scope() as session:
                report_worker(session, self.name_, self.settings.clip_model, self.status,
                              self.error)
        except Exception as exc:  # noqa: BLE001 - a DB hiccup must not stop the worker
            log.warning("worker heartbeat failed: %s", exc)

    def run(self) -> None:
        settings = self.settings
        self.beat()
        try:
            import lasst.pipeline  # noqa: F401

            get_clip(settings.clip_model, settings.device, "auto")
            self.status = "loaded"  # get_clip logged it once, with its device and time
        except Exception as exc:  # noqa: BLE001 - jobs will fail with the same message
            self.status = "failed"
            self.error = model_error(settings.clip_model, exc)
            log.error("cannot preload the CLIP model: %s", self.error)
        every = max(0.5, min(5.0, settings.heartbeat_stale_s / 4))
        while True:
            self.beat()
            if self._halt.wait(every):
                return

    def stop(self) -> None:
        self._halt.set()
        try:
            with session_scope() as session:
                forget_worker(session, self.name_)
        except Exception as exc:  # noqa: BLE001 - its row goes stale instead
            log.warning("could not remove this worker's heartbeat row: %s", exc)


def model_error(model: str, exc: BaseException) -> str:
    from lasst.clip import ModelUnavailableError

    cause = (MODEL_NOT_FOUND if isinstance(exc, ModelUnavailableError)
             else f"{type(exc).__name__}: {exc}")
    return model_unavailable(model, cause)


_reporter: ModelReporter | None = None


def start_preload() -> None:
    """Once per process (a solo worker sends both signals that call this)."""
    global _reporter
    if _reporter is not None:
        return
    _reporter = ModelReporter()
    _reporter.start()


def stop_reporter() -> None:
    if _reporter is not None:
        _reporter.stop()
