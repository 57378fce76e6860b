"""``/experiments``: a matrix of scenes x prompt sets x variants x seeds as one request,
expanded into jobs; its status, Table 2 and the per-job table."""
