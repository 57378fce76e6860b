"""The job queue's contract: the task's name, the queue, the broker configuration, a sender.

One task, ``lasst.run_job(job_id)``; every other input comes from the database. Delivery is
at-least-once (late acknowledgement, prefetch 1, a Redis visibility timeout above the hard time
limit); the task's conditional claim in the jobs table makes a duplicate delivery a no-op.

Sending needs no worker code: the sender is a Celery app with the same configuration and no
tasks; ``worker.app`` builds the consuming app from the same ``make_celery``.
"""
from __future__ import annotations

import threading

from celery import Celery

from server.core.settings import get_settings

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


_lock = threading.Lock()
_senders: dict[str, Celery] = {}


def _sender() -> Celery:
    broker = get_settings().resolved_broker_url
    with _lock:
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
