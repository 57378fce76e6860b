"""Experiments: the paper's ablation matrix as one object, and Tables 1 and 2 from its jobs.

Pure library code (no web imports): the command line and the service expand an experiment and
compute its tables with the same functions.

- `ExperimentSpec`, `RunSpec`, `SceneRef`, `Variant`, `PAPER_VARIANTS`: the description;
  `ExperimentSpec.from_dict(body, scenes)` reads the service's request body.
- `plan(spec, max_jobs)` -> `ExperimentPlan(jobs, skipped)`; `expand(spec, max_jobs)` -> jobs;
  `content_key(scene_id, prompts, settings)`; `comparison_pairs(jobs)`: the study's pairs
  (each variant against the base, paired by run and seed).
- `read_report_scores(report)`, `job_record(job, job_id, report, experiment)`,
  `table2(records)`, `seed_spread(records)`, `runs_rows(records)`, `write_tables(dir, ...)`, `table2_json`.
- `csv_text(rows, fields)`, `csv_lines(header, rows)`, `csv_cell`: the one CSV writer, which
  neutralises cells a spreadsheet would run as formulas (`csvfile`).
- `plots.plot_table2(rows, path)`, `plots.plot_results(rows, path)` (matplotlib, imported on use).
"""

from .csvfile import FORMULA_STARTS, csv_cell, csv_lines, csv_text
from .spec import (DEFAULT_MAX_JOBS, PAPER_VARIANTS, ComparisonPair, ExperimentPlan,
                   ExperimentSpec, PlannedJob, RunSpec, SceneRef, SkippedJobs, Variant, comparison_pairs, content_key,
                   expand, plan)
from .tables import (RUNS_FIELDS, TABLE2_FIELDS, CategoryScores, JobRecord, job_record,
                     read_report_scores, runs_rows, seed_spread, table2, table2_json, write_csv,
                     write_tables)

__all__ = [
    "DEFAULT_MAX_JOBS", "PAPER_VARIANTS", "ExperimentPlan", "ExperimentSpec", "PlannedJob",
    "RunSpec", "SceneRef", "SkippedJobs", "Variant", "content_key", "expand", "plan",
    "ComparisonPair", "comparison_pairs", "FORMULA_STARTS", "csv_cell", "csv_lines",
    "RUNS_FIELDS", "TABLE2_FIELDS", "CategoryScores", "JobRecord", "csv_text", "job_record",
    "read_report_scores", "runs_rows", "seed_spread", "table2", "table2_json", "write_csv", "write_tables",
]
