"""The body of the job task (``lasst.run_job(job_id)``): ``execute_job`` runs one job in this
process; ``worker.tasks`` is the Celery task that calls it.

A run, step by step:

1. claim the job with one conditional UPDATE (queued -> running, or a running job whose heartbeat
   stopped -> running under a new attempt number); a message for a job that is finished, cancelled
   or owned by a live worker is dropped;
2. remove what an earlier, killed attempt left (``results/.<id>.tmp-*``, a partial
   ``results/<id>``), or adopt a complete result a killed attempt wrote but could not record;
3. load the scene (from local copies of its stored files) and CLIP, run
   ``lasst.pipeline.run_to_directory`` into the storage's ``output_dir`` for ``results/<id>``
   (the data directory itself, or a local directory sent to the object store afterwards with
   ``report.json`` last; the run writes the mesh and its exports into a temporary directory and
   renames it), while a monitor thread writes progress and a heartbeat at most every
   ``progress_interval_s`` and watches the cancel flag and the time limits;
4. record the final status only if this attempt still owns the job.

One mechanism stops a run, whoever asks (a cancel, a DELETE, the soft or the hard time limit,
the job lost to another attempt): the monitor sets its flag, which the run reads in every
phase (``lasst.cancel.checkpoint``: loading, the view search's batches, each iteration, the
exports), so it ends within about a second, in any pool (``lasst serve``'s worker is solo, where
Celery enforces no time limit). Should the run not end within ``CANCEL_GRACE_S`` (stuck in code
without a checkpoint), ``Cancelled`` is raised in its thread; should that not end it either
within another ``CANCEL_GRACE_S``, the monitor records the outcome and ends the worker process
(its supervisor starts a new one; the message, acked late, finds the job finished).
"""
from __future__ import annotations

import ctypes
import logging
import os
import threading
import time
from typing import Any, Callable

from celery.exceptions import SoftTimeLimitExceeded

from lasst.report import REPORT_FILE, RunReport

from server.core.db import session_scope
from server.core.errors import ServiceError
from server.core.rows import get_scene
from server.core.scene_files import load_scene_for_job
from server.core.settings import Settings, get_settings
from server.core.storage import EXPORT_FORMATS
from server.jobs import lifecycle
from server.jobs.job_settings import check_job_memory
from server.jobs.progress import LossHistory, RunClock
from server.jobs.workers import get_clip, model_error, worker_name

log = logging.getLogger("lasst.worker")

#: Seconds a run may go on after its stop was asked before the next, harder step.
CANCEL_GRACE_S = 10.0
#: The worker's exit status when a run that would not stop ended the process.
STUCK_EXIT_CODE = 70


class JobMonitor(threading.Thread):
    """Writes progress + heartbeat, reads the cancel flag, enforces the soft time limit."""

    def __init__(self, settings: Settings, claim: lifecycle.Claim,
                 grace_s: float = CANCEL_GRACE_S) -> None:
        super().__init__(name=f"monitor-{claim.job.id[:8]}", daemon=True)
        self.grace_s = grace_s
        self.run_thread = threading.current_thread()
        self.stop_asked_at: float | None = None
        self.interrupted = False
        self.done = threading.Event()
        self.settings = settings
        self.claim = claim
        self.job_id = claim.job.id
        self.interval = settings.progress_interval_s
        self.heartbeat_every = max(self.interval, min(5.0, settings.heartbeat_stale_s / 4))
        self.started = time.monotonic()
        self._latest: dict[str, Any] | None = None
        self._written: dict[str, Any] | None = None
        self._last_write = 0.0
        self.losses = LossHistory()
        self.clock = RunClock()
        self._losses_written: tuple[int, int] | None = None
        self._pending_versions: tuple[int, int] | None = None
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self.cancel = threading.Event()
        self.lost = False
        self.timed_out = False

    # called by the pipeline every iteration and when a phase starts (cheap: no I/O here)
    def on_progress(self, ev) -> None:
        # under the lock: a write sees the row's progress and the clock of the same moment
        with self._lock:
            self._on_progress(ev)

    def _on_progress(self, ev) -> None:
        phase = getattr(ev, "phase", "optimising")
        index = int(ev.category_index) + 1
        latest = dict(self._latest or {})
        latest.update(category_index=index, category_count=int(ev.category_count),
                      iterations=int(ev.iterations), phase=phase)
        if ev.category_name:
            latest["category_name"] = str(ev.category_name)[:64]
        if ev.iteration == 0:
            self.clock.enter(phase, index, str(ev.category_name)[:64])
            if phase in ("searching views", "optimising"):
                latest.update(iteration=0, loss=None)
                self.losses.start(index - 1, str(ev.category_name)[:64])
        else:
            self.clock.iteration(index, str(ev.category_name)[:64])
            latest.update(iteration=int(ev.iteration),
                          loss=float(ev.loss) if ev.loss == ev.loss else None)
            self.losses.add(index - 1, str(ev.category_name)[:64], int(ev.iteration), {
                "semantic": getattr(ev, "semantic", None),
                "forbidden": getattr(ev, "forbidden", None),
                "regularization": getattr(ev, "regularization", None), "total": ev.loss})
        self._latest = latest

    def _losses_if_changed(self) -> tuple[dict[str, Any], dict[str, Any]] | None:
        """The curve and the clock, when they changed since the last write (call under the
        lock; ``_pending_versions`` become the written ones once the write succeeded)."""
        versions = (self.losses.version, self.clock.version)
        if versions == self._losses_written:
            return None
        self._pending_versions = versions
        return self.losses.snapshot(), self.clock.snapshot()

    def should_cancel(self) -> bool:
        return self.cancel.is_set()

    def run(self) -> None:
        while not self._halt.wait(self.interval):
            try:
                self.tick()
            except Exception as exc:  # noqa: BLE001 - a DB hiccup must not kill the job
                log.warning("job %s: progress write failed: %s", self.job_id, exc)
            self.enforce_stop()

    def enforce_stop(self) -> None:
        """The harder steps of a stop the run has not obeyed (see the module docstring)."""
        if not self.cancel.is_set() or self.done.is_set():
            return
        now = time.monotonic()
        if self.stop_asked_at is None:
            self.stop_asked_at = now
            return
        waited = now - self.stop_asked_at
        if waited >= self.grace_s and not self.interrupted:
            self.interrupted = True
            log.warning("job %s: the run did not stop within %.0f s; interrupting it",
                        self.job_id, self.grace_s)
            from lasst.pipeline import Cancelled

            ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(self.run_thread.ident),
                                                       ctypes.py_object(Cancelled))
        elif waited >= 2 * self.grace_s:
            self.end_process()

    def end_process(self) -> None:
        """Record the outcome of a run that will not stop, then end this worker process."""
        log.error("job %s: the run did not stop within %.0f s of being interrupted; ending the "
                  "worker process (pid %d)", self.job_id, self.grace_s, os.getpid())
        try:
            with session_scope() as session:
                if self.lost:
                    pass
                elif self.timed_out:
                    lifecycle.fail(session, self.claim, self.time_limit_sentence(),
                                   self.last_progress)
                else:
                    lifecycle.cancelled(session, self.claim, self.last_progress)
        finally:
            os._exit(STUCK_EXIT_CODE)

    def time_limit_sentence(self) -> str:
        elapsed = time.monotonic() - self.started
        limit = (self.settings.job_time_limit_s if elapsed >= self.settings.job_time_limit_s
                 else self.settings.soft_time_limit_s)
        return f"time limit of {limit} s exceeded"

    def tick(self) -> None:
        if time.monotonic() - self.started > self.settings.soft_time_limit_s:
            self.timed_out = True
            self.cancel.set()
        with self._lock:
            latest = self._latest
            losses = self._losses_if_changed()
        now = time.monotonic()
        with session_scope() as session:
            if (latest != self._written or losses is not None
                    or now - self._last_write >= self.heartbeat_every):
                owned, cancel = lifecycle.heartbeat(session, self.claim, latest, losses=losses)
                if losses is not None:
                    self._losses_written = self._pending_versions
                self._written = latest
                self._last_write = now
                if not owned:
                    self.lost = True
                    self.cancel.set()
                    return
            else:
                cancel = lifecycle.cancel_requested(session, self.job_id)
        if cancel:
            self.cancel.set()

    def stop(self) -> None:
        self.done.set()
        self._halt.set()
        if self.is_alive():
            self.join(timeout=10)
        if self.lost or self._losses_written == (self.losses.version, self.clock.version):
            return
        try:  # the curve's last iterations, before the final status is recorded
            with self._lock:
                snapshot = self._losses_if_changed()
            if snapshot is not None:
                with session_scope() as session:
                    lifecycle.record_losses(session, self.claim, *snapshot)
                self._losses_written = self._pending_versions
        except Exception as exc:  # noqa: BLE001 - the curve is a view; the result stands
            log.warning("job %s: loss curve write failed: %s", self.job_id, exc)

    @property
    def last_progress(self) -> dict[str, Any] | None:
        return self._latest


def _outcome(job_id: str, attempt: int, ok: bool, status: str, detail: str = "",
             elapsed_s: float | None = None) -> str:
    """``status`` once recorded; ``skipped`` when the attempt had lost the job."""
    if not ok:
        log.warning("job %s: attempt %d lost ownership; result not recorded", job_id, attempt)
        return "skipped"
    took = f" after {elapsed_s:.1f} s" if elapsed_s is not None else ""
    log.log(logging.WARNING if status == "failed" else logging.INFO, "job %s: %s%s%s", job_id,
            status, took, f": {detail}" if detail else "")
    return status


def execute_job(job_id: str, worker: str | None = None) -> str:
    """Run one job to a final status; returns that status, or ``skipped``."""
    outcome = _execute_job(job_id, worker)
    if outcome == "skipped":
        _remove_files_of_deleted_job(job_id)
    return outcome


def _remove_files_of_deleted_job(job_id: str) -> None:
    """A job deleted while it ran may have written its results after the DELETE removed its
    files: whoever finds the row gone removes them."""
    from server.core.models import Job

    with session_scope() as session:
        gone = session.get(Job, job_id) is None
    if gone:
        try:
            get_settings().storage.delete_job_files(job_id)
        except (OSError, ValueError) as exc:  # a malformed id from a message names no files
            log.warning("job %s: cannot remove its files: %s", job_id, exc)


def _execute_job(job_id: str, worker: str | None = None) -> str:
    settings = get_settings()
    storage = settings.storage
    worker = worker or worker_name()
    with session_scope() as session:
        claim = lifecycle.claim(session, settings, job_id, worker)
    if claim is None:
        log.info("job %s: not claimable (finished, cancelled or running elsewhere); skipped", job_id)
        return "skipped"
    job, attempt = claim.job, claim.attempt
    log.info("job %s: attempt %d started on %s", job_id, attempt, worker)
    started = time.monotonic()

    def record(status: str, transition: Callable[[Any], bool], detail: str = "") -> str:
        with session_scope() as session:
            ok = transition(session)
        return _outcome(job_id, attempt, ok, status, detail, time.monotonic() - started)

    def fail(error: str, progress: dict[str, Any] | None = None) -> str:
        return record("failed", lambda s: lifecycle.fail(s, claim, error, progress), error)

    storage.remove_partial_results(job.id)
    result_ref = storage.result_ref(job.id)
    with session_scope() as session:
        adopted = lifecycle.adopt(session, storage, claim)
    if adopted is not None:
        # A killed attempt finished writing but died before recording it: that result stands.
        return _outcome(job_id, attempt, adopted, "succeeded")
    storage.delete(result_ref)

    monitor = JobMonitor(settings, claim)
    monitor.start()
    try:
        from lasst.cancel import cancel_checks, checkpoint
        from lasst.clip import ModelUnavailableError
        from lasst.pipeline import Cancelled, run_to_directory
        from lasst.prompts import check_prompt_tokens, guide_counter
        from lasst.scene import SceneError
        from lasst.settings import StylizeSettings

        try:
            with cancel_checks(monitor.should_cancel):
                # Checked again here, before anything is allocated: a row may hold settings the
                # API never checked (one written by hand).
                st = StylizeSettings.from_dict(job.settings).replace(
                    device=settings.device, threads=settings.threads
                )
                with session_scope() as session:
                    scene_row = get_scene(session, job.scene_id)
                check_job_memory(job.settings, scene_row.num_vertices, scene_row.num_faces,
                                 settings.max_job_memory_mb)
                scene = load_scene_for_job(storage, scene_row, job.settings.get("mask", "gt"))
                checkpoint("loading")
                clip = get_clip(settings.clip_model, settings.device, st.precision)
                checkpoint("loading")
                # The API may have had only a lower bound of the prompts' length (no tokenizer
                # at hand): the model's own tokenizer has the final word, before anything runs.
                check_prompt_tokens(list(job.prompts.items()), st, guide_counter(clip))
                with storage.output_dir(result_ref, last=REPORT_FILE) as out_dir:
                    report = RunReport.from_json(run_to_directory(
                        scene, dict(job.prompts), st, clip, out_dir,
                        progress=monitor.on_progress, should_cancel=monitor.should_cancel,
                        log=lambda msg: log.info("job %s: %s", job_id, msg),
                        formats=EXPORT_FORMATS,
                    ))
        except Cancelled:
            monitor.stop()
            if monitor.lost:
                return "skipped"
            if monitor.timed_out:
                return fail(monitor.time_limit_sentence(), monitor.last_progress)
            return record("cancelled", lambda s: lifecycle.cancelled(s, claim, monitor.last_progress))
        except SoftTimeLimitExceeded:
            return fail(monitor.time_limit_sentence(), monitor.last_progress)
        except ServiceError as exc:
            return fail(exc.detail)
        except ModelUnavailableError as exc:
            return fail(model_error(settings.clip_model, exc))
        except (SceneError, ValueError) as exc:
            return fail(str(exc))
        except MemoryError:
            return fail("out of memory")
        except Exception as exc:  # noqa: BLE001 - recorded on the job, full trace in the log
            log.exception("job %s failed", job_id)
            return fail(f"internal error: {type(exc).__name__}: {exc}")
        monitor.stop()
        if monitor.lost:
            return "skipped"
        final = dict(monitor.last_progress or {})
        if final.get("iterations"):
            final["iteration"] = final["iterations"]
        total_s = round(time.monotonic() - started, 3)
        return record("succeeded", lambda s: lifecycle.succeed(
            s, claim, report, result_dir=result_ref, total_s=total_s,
            progress=final or None))
    finally:
        monitor.stop()


def reap_once(settings: Settings | None = None) -> list[str]:
    """One pass of the periodic recovery: orphaned running jobs back to the queue, then queued
    jobs whose messages the broker lost sent again."""
    settings = settings or get_settings()
    with session_scope() as session:
        sent = lifecycle.recover(session, settings)
    with session_scope() as session:
        return sent + lifecycle.resend_stranded(session, settings)
