"""The researchers' web app (``/app``): pages over the job service's scenes, jobs and
experiments, a sub-application mounted by the composition root (``server.webapp.app.mount``),
which adds the study's pages (``study_app.web``) to it."""
