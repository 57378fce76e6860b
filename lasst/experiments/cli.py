"""`lasst experiment run|submit`: the parser group and its handler (lasst.cli wires them in)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from ..env import DEFAULT_CLIP_MODEL, read_env
from .spec import DEFAULT_MAX_JOBS

log = logging.getLogger("lasst")


def _default_max_jobs() -> int:
    value = read_env().max_experiment_jobs
    return DEFAULT_MAX_JOBS if value is None else value


def add_experiment_parser(sub) -> None:
    """Add `experiment` with its `run` and `submit` commands to lasst's subparsers."""
    ex = sub.add_parser("experiment", help="run or submit a whole ablation matrix",
                        description="An experiment file (TOML) names scene files, prompts per "
                                    "scene, variants (default: the paper's matrix), seeds, "
                                    "iterations and shared settings; see examples/paper.toml.")
    ex_sub = ex.add_subparsers(dest="experiment_command", metavar="ACTION")
    run = ex_sub.add_parser("run", help="run every job here, resumably, and write Table 2",
                            description="Run the experiment in this process; writes runs/JOB/ "
                                        "(each job's outputs), table2.csv, table2.json, runs.csv "
                                        "and table2.png into DIR. Jobs already finished in DIR "
                                        "are not run again.")
    run.add_argument("experiment", metavar="EXPERIMENT.toml")
    run.add_argument("--out", required=True, metavar="DIR", help="output directory")
    run.add_argument("--clip", default=None, metavar="MODEL",
                     help="CLIP model: hub id or local directory (default: the file's 'clip', "
                          f"$LASST_CLIP_MODEL, or {DEFAULT_CLIP_MODEL})")
    run.add_argument("--max-jobs", type=int, default=None, metavar="N",
                     help=f"refuse an experiment of more jobs (default: "
                          f"$LASST_MAX_EXPERIMENT_JOBS or {DEFAULT_MAX_JOBS})")
    run.add_argument("--quiet", action="store_true", help="no progress bars")
    submit = ex_sub.add_parser("submit", help="send the experiment to a lasst service",
                               description="Upload the experiment's scenes and create it on a "
                                           "service (POST /scenes, then POST /experiments).")
    submit.add_argument("experiment", metavar="EXPERIMENT.toml")
    submit.add_argument("--url", required=True, help="the service's base URL")
    submit.add_argument("--token", default=None,
                        help="API token (default: $LASST_API_TOKEN)")
    submit.add_argument("--max-jobs", type=int, default=None, metavar="N",
                        help=f"refuse an experiment of more jobs (default: "
                             f"$LASST_MAX_EXPERIMENT_JOBS or {DEFAULT_MAX_JOBS})")
    submit.add_argument("--json", action="store_true",
                        help="print the service's whole answer (the experiment as JSON) instead "
                             "of its page's address and a summary")
    ex.set_defaults(experiment_parser=ex)


def cmd_experiment(args: argparse.Namespace) -> int:
    if args.experiment_command is None:
        args.experiment_parser.print_help()
        return 2
    max_jobs = args.max_jobs if args.max_jobs is not None else _default_max_jobs()
    if max_jobs < 1:
        raise ValueError(f"--max-jobs must be at least 1; got {max_jobs}")
    if args.experiment_command == "submit":
        return _submit(args, max_jobs)
    return _run(args, max_jobs)


def _run(args: argparse.Namespace, max_jobs: int) -> int:
    from ..clip import load_clip
    from ..prompts import check_prompt_tokens, guide_counter
    from .local import load_experiment, run_experiment
    from .spec import plan

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output {out} exists and is not a directory")
    exp = load_experiment(args.experiment)
    the_plan = plan(exp.spec, max_jobs)          # bad input fails before the model loads
    log.info("experiment '%s': %d jobs (%d runs x %d variants x %d seeds, %d run x variant "
             "skipped)", exp.spec.name, len(the_plan.jobs), len(exp.spec.runs),
             len(exp.spec.variants), len(exp.spec.seeds), len(the_plan.skipped))
    model = args.clip or exp.clip or read_env().clip_model or DEFAULT_CLIP_MODEL
    first = the_plan.jobs[0].settings
    start = time.perf_counter()
    clip = load_clip(model, first.device, first.precision)
    log.info("loaded CLIP %s on %s (%s) in %.1f s", model, clip.device, clip.precision,
             time.perf_counter() - start)
    counter = guide_counter(clip)
    for job in the_plan.jobs:               # a prompt CLIP would cut fails before any job runs
        check_prompt_tokens(job.prompts, job.settings, counter)
    try:
        outcome = run_experiment(exp, out, clip, max_jobs=max_jobs, quiet=args.quiet,
                                 log=log.warning)
    except KeyboardInterrupt:
        print(f"lasst: interrupted; the jobs finished so far are kept in {out}: run the same "
              f"command again to resume", file=sys.stderr)
        return 130
    # The summary is printed even with --quiet: it is the command's result.
    print(f"lasst: {len(outcome.ran)} jobs run, {len(outcome.reused)} already finished, "
          f"{len(outcome.failures)} failed; wrote {out}", file=sys.stderr)
    return 1 if outcome.failures else 0


def _submit(args: argparse.Namespace, max_jobs: int) -> int:
    import json

    from .client import SubmitError, submit_experiment, summary

    token = args.token or read_env().api_token
    try:
        sub = submit_experiment(args.experiment, args.url, token, max_jobs, log=log.info)
    except SubmitError as exc:
        print(f"lasst: error: {exc}", file=sys.stderr)
        return 1
    lines = summary(sub, args.url)
    if args.json:       # stdout stays one JSON document; the page's address goes to stderr
        print(lines[0], file=sys.stderr, flush=True)
        print(json.dumps(sub.experiment, indent=2))
    else:
        print("\n".join(lines))
    return 0
