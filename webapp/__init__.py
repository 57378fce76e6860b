"""The researchers' web app (``/app``): pages over the job service's scenes, jobs and results.

The composition root that builds the FastAPI app calls ``webapp.mount(app)``.
"""
from webapp.routes import mount, router

__all__ = ["mount", "router"]
