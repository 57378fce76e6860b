"""The worker room: the Celery app (``worker.app``) and the job task (``worker.tasks``)."""
