"""The Celery application that runs jobs: the queue's contract (``server.jobs.workers``) plus the
task module ``worker.tasks``.

Start a worker with ``lasst worker`` or ``celery -A worker.app worker --pool=solo --concurrency=1``.
"""
from __future__ import annotations

from server.jobs.workers import make_celery

celery_app = make_celery(include=("worker.tasks",))
# What a library prints (not our log lines) is logged at INFO: it is not a warning.
celery_app.conf.worker_redirect_stdouts_level = "INFO"
app = celery_app  # `celery -A worker.app` finds `app`
