"""``/scenes/{id}/results`` and ``/results``: results of a scene made by other code."""
