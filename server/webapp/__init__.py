"""The researchers' web app (``/app``): pages over the job service's scenes, jobs and results.

The composition root (``server.app``) calls ``server.webapp.mount(app)``.
"""
from server.webapp.routes import mount, router

__all__ = ["mount", "router"]
