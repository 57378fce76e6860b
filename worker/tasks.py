"""The Celery task ``lasst.run_job(job_id)``, a thin call of ``server.jobs.run.execute_job``, and
the worker's signals: the model's preload, the reaper (recovery and the retention sweep).
"""
from __future__ import annotations

import logging
import os
import threading
from typing import Any

from celery.signals import (after_setup_logger, worker_process_init, worker_process_shutdown,
                            worker_ready, worker_shutdown)

from server.core.settings import get_settings
from server.deletion import retention
from server.jobs.run import execute_job, reap_once
from server.jobs.workers import TASK_NAME, start_preload, stop_reporter
from study_app.job_holders import register as register_study_job_holder
from worker.app import celery_app

log = logging.getLogger("lasst.worker")
# The retention sweep deletes jobs: the study tells it which it shows.
register_study_job_holder()

# A worker's log is read by people: no progress bars of the model's loading (Celery would log
# each redraw of one as a line); each job's outcome is our own line, not Celery's
# "Task ... succeeded in 3 s: 'failed'" for a job that failed inside its lifecycle.
os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
_TRACE_LOGGER = "celery.app.trace"


@after_setup_logger.connect
def _quiet_task_trace(loglevel=None, **_: Any) -> None:
    level = logging.getLevelName(loglevel) if isinstance(loglevel, str) else loglevel
    if not isinstance(level, int) or level > logging.DEBUG:
        logging.getLogger(_TRACE_LOGGER).setLevel(logging.WARNING)


logging.getLogger(_TRACE_LOGGER).setLevel(logging.WARNING)


@celery_app.task(name=TASK_NAME, bind=True, acks_late=True, reject_on_worker_lost=True,
                 ignore_result=True)
def run_job(self, job_id: str) -> str:
    if not isinstance(job_id, str) or len(job_id) > 64:
        log.error("dropping a message with a bad job id: %r", job_id)
        return "skipped"
    return execute_job(job_id)


# --- the reaper: orphaned running jobs (their worker died) go back to the queue ---------------
_reaper_stop = threading.Event()


def _reaper_loop() -> None:
    settings = get_settings()
    while True:
        try:
            ids = reap_once(settings)
            if ids:
                log.warning("re-queued orphaned jobs: %s", ", ".join(ids))
            if settings.result_ttl_days:
                expired = retention.sweep(settings.storage, settings.result_ttl_days)
                if expired:
                    log.info("deleted %d job(s) and experiment(s) older than "
                             "LASST_RESULT_TTL_DAYS=%g", len(expired), settings.result_ttl_days)
        except Exception as exc:  # noqa: BLE001
            log.warning("reaper: %s", exc)
        if _reaper_stop.wait(settings.reaper_interval_s):
            return


@worker_ready.connect
def _start_reaper(sender=None, **_: Any) -> None:
    settings = get_settings()
    try:
        # Local copies and outputs a killed worker of this host left (none is younger than a job).
        settings.storage.remove_stale_staging(older_than_s=max(3600.0, settings.job_time_limit_s))
    except OSError as exc:
        log.warning("could not remove stale temporary files: %s", exc)
    threading.Thread(target=_reaper_loop, name="lasst-reaper", daemon=True).start()
    # Preload here only where jobs run in this process (solo/threads pools); a prefork parent
    # must not load torch before forking, its children preload in worker_process_init.
    pool = getattr(sender, "pool", None)
    if pool is not None and type(pool).__module__.rsplit(".", 1)[-1] in ("solo", "thread"):
        start_preload()


@worker_process_init.connect
def _child_init(**_: Any) -> None:
    start_preload()


@worker_process_shutdown.connect
def _child_shutdown(**_: Any) -> None:
    stop_reporter()


@worker_shutdown.connect
def _stop_reaper(**_: Any) -> None:
    _reaper_stop.set()
    stop_reporter()
