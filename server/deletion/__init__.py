"""Deleting across domains: a job, a scene with its jobs, an experiment with its jobs (by request
or by the retention sweep). It sits above the domains whose rows it deletes and imports their
tables, the study's included, to find what holds a job."""
