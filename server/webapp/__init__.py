"""The researchers' web app (``/app``): pages over the job service's scenes, jobs, experiments
and studies, a sub-application mounted by the composition root (``server.webapp.app.mount``)."""
