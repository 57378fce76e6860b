"""The job service around ``lasst``: ``server.core`` (shared), the rooms ``server.health``,
``server.scenes`` and ``server.jobs`` (with ``worker`` and ``study_app`` beside them), and the
composition root ``server.app`` / ``server.cli``. See docs/architecture.md."""
