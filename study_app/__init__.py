"""The A/B user-study toolbox: a room of the service, mounted by ``server.app`` under ``/study``
(participant pages) and ``/studies`` (the researcher's JSON and CSV)."""
