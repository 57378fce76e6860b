"""The worker process: the Celery app (``worker.app``) and its task (``worker.tasks``), which
calls the job's body in ``server.jobs.run``."""
