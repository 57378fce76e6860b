"""The job task: ``lasst.run_job(job_id)``.

A run, step by step:

1. claim the job with one conditional UPDATE (queued -> running, or a running job whose heartbeat
   stopped -> running under a new attempt number); a message for a job that is finished, cancelled
   or owned by a live worker is dropped;
2. remove what an earlier, killed attempt left (``results/.<id>.tmp-*``, a partial
   ``results/<id>``), or adopt a complete result a killed attempt wrote but could not record;
3. load the scene and CLIP, run ``lasst.pipeline.run_to_directory`` into ``results/<id>`` (it
   writes a temporary directory and renames it), while a monitor thread writes progress and a
   heartbeat at most every ``progress_interval_s`` and watches the cancel flag and the soft limit;
4. record the final status only if this attempt still owns the job.
"""
from __future__ import annotations

import logging
import shutil
import threading
import time
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded
from celery.signals import worker_process_init, worker_ready, worker_shutdown

from server import services
from server.db import session_scope
from server.settings import Settings, get_settings
from worker.app import TASK_NAME, celery_app

log = logging.getLogger("lasst.worker")

_clip_cache: dict[tuple[str, str, str], Any] = {}
_clip_lock = threading.Lock()


def _get_clip(model: str, device: str, precision: str):
    """CLIP stays loaded between jobs of one worker process (loading costs seconds)."""
    from lasst.clip import load_clip

    key = (model, device, precision)
    with _clip_lock:
        clip = _clip_cache.get(key)
        if clip is None:
            _clip_cache.clear()
            clip = load_clip(model, device, precision)
            _clip_cache[key] = clip
        return clip


def _preload() -> None:
    """Import the pipeline and load CLIP before the first job arrives; report a missing model."""
    settings = get_settings()
    try:
        import lasst.pipeline  # noqa: F401

        _get_clip(settings.clip_model, settings.device, "auto")
        log.info("CLIP model %s loaded", settings.clip_model)
    except Exception as exc:  # noqa: BLE001 - jobs will fail with the same message
        log.error("cannot preload the CLIP model: %s", exc)


def _start_preload() -> None:
    threading.Thread(target=_preload, name="lasst-preload", daemon=True).start()


class JobMonitor(threading.Thread):
    """Writes progress + heartbeat, reads the cancel flag, enforces the soft time limit."""

    def __init__(self, settings: Settings, job_id: str, attempt: int) -> None:
        super().__init__(name=f"monitor-{job_id[:8]}", daemon=True)
        self.settings = settings
        self.job_id = job_id
        self.attempt = attempt
        self.interval = settings.progress_interval_s
        self.heartbeat_every = max(self.interval, min(5.0, settings.heartbeat_stale_s / 4))
        self.started = time.monotonic()
        self._latest: dict[str, Any] | None = None
        self._written: dict[str, Any] | None = None
        self._last_write = 0.0
        self._halt = threading.Event()
        self.cancel = threading.Event()
        self.lost = False
        self.timed_out = False

    # called by the pipeline every iteration (cheap: no I/O here)
    def on_progress(self, ev) -> None:
        self._latest = {
            "category_index": int(ev.category_index) + 1,
            "category_count": int(ev.category_count),
            "category_name": str(ev.category_name)[:64],
            "iteration": int(ev.iteration),
            "iterations": int(ev.iterations),
            "loss": float(ev.loss) if ev.loss == ev.loss else None,
        }

    def should_cancel(self) -> bool:
        return self.cancel.is_set()

    def run(self) -> None:
        while not self._halt.wait(self.interval):
            try:
                self.tick()
            except Exception as exc:  # noqa: BLE001 - a DB hiccup must not kill the job
                log.warning("job %s: progress write failed: %s", self.job_id, exc)

    def tick(self) -> None:
        if time.monotonic() - self.started > self.settings.soft_time_limit_s:
            self.timed_out = True
            self.cancel.set()
        latest = self._latest
        now = time.monotonic()
        with session_scope() as session:
            if latest != self._written or now - self._last_write >= self.heartbeat_every:
                owned, cancel = services.heartbeat(session, self.job_id, self.attempt, latest)
                self._written = latest
                self._last_write = now
                if not owned:
                    self.lost = True
                    self.cancel.set()
                    return
            else:
                cancel = services.cancel_requested(session, self.job_id)
        if cancel:
            self.cancel.set()

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout=10)

    @property
    def last_progress(self) -> dict[str, Any] | None:
        return self._latest


def _summaries(report: dict[str, Any], started: float, queued_s: float | None):
    cats = report.get("categories") or []
    scores = [c["clip_score"] for c in cats if isinstance(c.get("clip_score"), (int, float))]
    clip_score = float(sum(scores) / len(scores)) if scores else None
    timings: dict[str, Any] = {
        "queued_s": queued_s,
        "total_s": round(time.monotonic() - started, 3) if started else None,
        "categories": [
            {
                "name": c.get("name"),
                "preprocess_s": c.get("preprocess_seconds"),
                "optimize_s": c.get("optimize_seconds"),
                "clip_score": c.get("clip_score"),
            }
            for c in cats
        ],
    }
    return clip_score, timings


def execute_job(job_id: str, worker: str | None = None) -> str:
    """Run one job to a final status; returns that status, or ``skipped``."""
    import json

    settings = get_settings()
    worker = worker or services.worker_name()
    with session_scope() as session:
        claim = services.claim_job(session, settings, job_id, worker)
    if claim is None:
        log.info("job %s: not claimable (finished, cancelled or running elsewhere); skipped", job_id)
        return "skipped"
    job, attempt = claim.job, claim.attempt
    log.info("job %s: attempt %d started on %s", job_id, attempt, worker)
    started = time.monotonic()
    queued_s = None
    if job.started_at and job.created_at:
        queued_s = round((job.started_at - job.created_at).total_seconds(), 3)

    results_root = settings.results_dir
    results_root.mkdir(parents=True, exist_ok=True)
    out_dir = results_root / job.id
    rel_out = f"results/{job.id}"
    for stale in results_root.glob(f".{job.id}.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)

    def finish(status: str, **kw: Any) -> str:
        with session_scope() as session:
            ok = services.finish_job(session, job.id, attempt, status, **kw)
        if not ok:
            log.warning("job %s: attempt %d lost ownership; result not recorded", job_id, attempt)
            return "skipped"
        log.info("job %s: %s", job_id, status)
        return status

    report_path = out_dir / "report.json"
    if report_path.is_file():
        # A killed attempt finished writing but died before recording it: adopt that result.
        try:
            report = json.loads(report_path.read_text())
        except (OSError, ValueError):
            report = None
        if report is not None:
            clip_score, timings = _summaries(report, 0.0, queued_s)
            cats = report.get("categories") or []
            progress = None
            if cats:
                last = cats[-1]
                progress = {"category_index": len(cats), "category_count": len(cats),
                            "category_name": str(last.get("name", ""))[:64],
                            "iteration": last.get("iterations"), "iterations": last.get("iterations")}
            return finish("succeeded", clip_score=clip_score, timings=timings, result_dir=rel_out,
                          progress=progress)
    if out_dir.exists():
        shutil.rmtree(out_dir, ignore_errors=True)

    monitor = JobMonitor(settings, job.id, attempt)
    monitor.start()
    try:
        from lasst.clip import ModelUnavailableError
        from lasst.pipeline import Cancelled, run_to_directory
        from lasst.scene import SceneError
        from lasst.settings import StylizeSettings

        try:
            with session_scope() as session:
                scene_row = services.get_scene(session, job.scene_id)
            scene = services.load_scene_for_job(settings, scene_row, job.settings.get("mask", "gt"))
            st = StylizeSettings.from_dict(job.settings).replace(
                device=settings.device, threads=settings.threads
            )
            clip = _get_clip(settings.clip_model, settings.device, st.precision)
            report = run_to_directory(
                scene, dict(job.prompts), st, clip, out_dir,
                progress=monitor.on_progress, should_cancel=monitor.should_cancel,
                log=lambda msg: log.info("job %s: %s", job_id, msg),
            )
        except Cancelled:
            monitor.stop()
            if monitor.lost:
                return "skipped"
            if monitor.timed_out:
                return finish("failed", error=f"time limit of {settings.soft_time_limit_s} s exceeded",
                              progress=monitor.last_progress)
            return finish("cancelled", progress=monitor.last_progress)
        except SoftTimeLimitExceeded:
            return finish("failed", error=f"time limit of {settings.soft_time_limit_s} s exceeded",
                          progress=monitor.last_progress)
        except services.ServiceError as exc:
            return finish("failed", error=exc.detail)
        except (SceneError, ModelUnavailableError, ValueError) as exc:
            return finish("failed", error=str(exc))
        except MemoryError:
            return finish("failed", error="out of memory")
        except Exception as exc:  # noqa: BLE001 - recorded on the job, full trace in the log
            log.exception("job %s failed", job_id)
            return finish("failed", error=f"internal error: {type(exc).__name__}: {exc}")
        monitor.stop()
        if monitor.lost:
            return "skipped"
        clip_score, timings = _summaries(report, started, queued_s)
        final = dict(monitor.last_progress or {})
        if final.get("iterations"):
            final["iteration"] = final["iterations"]
        return finish("succeeded", clip_score=clip_score, timings=timings, result_dir=rel_out,
                      progress=final or None)
    finally:
        monitor.stop()


@celery_app.task(name=TASK_NAME, bind=True, acks_late=True, reject_on_worker_lost=True,
                 ignore_result=True)
def run_job(self, job_id: str) -> str:
    if not isinstance(job_id, str) or len(job_id) > 64:
        log.error("dropping a message with a bad job id: %r", job_id)
        return "skipped"
    return execute_job(job_id)


# --- the reaper: orphaned running jobs (their worker died) go back to the queue ---------------
_reaper_stop = threading.Event()


def reap_once(settings: Settings | None = None) -> list[str]:
    settings = settings or get_settings()
    with session_scope() as session:
        ids = services.requeue_stale_jobs(session, settings)
    return services.enqueue_many(ids)


def _reaper_loop() -> None:
    settings = get_settings()
    while True:
        try:
            ids = reap_once(settings)
            if ids:
                log.warning("re-queued orphaned jobs: %s", ", ".join(ids))
        except Exception as exc:  # noqa: BLE001
            log.warning("reaper: %s", exc)
        if _reaper_stop.wait(settings.reaper_interval_s):
            return


@worker_ready.connect
def _start_reaper(sender=None, **_: Any) -> None:
    threading.Thread(target=_reaper_loop, name="lasst-reaper", daemon=True).start()
    # Preload here only where jobs run in this process (solo/threads pools); a prefork parent
    # must not load torch before forking, its children preload in worker_process_init.
    pool = getattr(sender, "pool", None)
    if pool is not None and type(pool).__module__.rsplit(".", 1)[-1] in ("solo", "thread"):
        _start_preload()


@worker_process_init.connect
def _child_init(**_: Any) -> None:
    _start_preload()


@worker_shutdown.connect
def _stop_reaper(**_: Any) -> None:
    _reaper_stop.set()
