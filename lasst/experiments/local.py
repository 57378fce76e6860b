"""An experiment file (TOML) on local scene files, and running it in this process.

The file::

    name = "my-ablation"
    seeds = [0, 1]                 # default [0]
    iterations = 700               # default: lasst's
    clip = "openai/clip-vit-base-patch32"   # optional; --clip wins

    [options]                      # any lasst stylize setting, shared by every job
    image_size = 224

    [scenes.scene0000_00]          # a name of your choice; paths are relative to this file
    dataset = "scannet"            # scannet, scenenn or other
    mesh = "scans/scene0000_00/scene0000_00_vh_clean_2.ply"
    labels = "scans/scene0000_00/scene0000_00_vh_clean_2.labels.ply"   # optional
    predicted_labels = "predictions/scene0000_00.txt"                  # optional

    [[runs]]
    scene = "scene0000_00"
    prompts = { floor = "wooden floor", sofa = "leather sofa" }

    [variants]                     # optional; default: the paper's matrix. First = base.
    base = { sampling = "lasst", mask = "gt", regularization = "hsv" }
    "sampling=text2mesh" = { sampling = "text2mesh" }

`run_experiment` runs every planned job through `lasst.pipeline.run_to_directory` (the call
`lasst stylize` makes) into DIR/runs/JOB_ID/, skipping jobs whose finished report is already
there, then writes table2.csv, table2.json, runs.csv and table2.png into DIR.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_json
from ..report import REPORT_FILE
from ..settings import read_toml
from .spec import (DEFAULT_MAX_JOBS, ExperimentPlan, ExperimentSpec, PlannedJob, SceneRef, plan)
from .tables import JobRecord, job_record, read_report_scores, write_tables

_TOP_KEYS = {"name", "seeds", "iterations", "clip", "options", "scenes", "runs", "variants"}
_SCENE_KEYS = {"dataset", "mesh", "labels", "predicted_labels"}
JOB_FILE = "job.json"


@dataclass
class LocalScene:
    """A scene named in the experiment file, loaded once (ground truth, and predicted labels)."""

    name: str
    dataset: str
    mesh: Path
    labels: Path | None
    predicted_labels: Path | None
    ref: SceneRef
    scene: Any                                # lasst.scene.Scene with ground-truth labels
    predicted: np.ndarray | None = None       # predicted label per vertex

    def for_mask(self, mask: str):
        """The scene a job with `mask` runs on: predicted labels for mask=predicted."""
        if mask == "predicted":
            return dataclasses.replace(self.scene, labels=self.predicted)
        return self.scene


@dataclass
class LocalExperiment:
    path: Path
    spec: ExperimentSpec
    scenes: dict[str, LocalScene]
    clip: str | None = None
    files: dict[str, dict[str, str]] = field(default_factory=dict)   # scene -> role -> path


def _digest(paths: list[tuple[str, Path | None]]) -> str:
    h = hashlib.sha256()
    for role, p in paths:
        h.update(role.encode() + b"\0")
        if p is None:
            h.update(b"-\0")
            continue
        with open(p, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return "sha256:" + h.hexdigest()


def _load_scene(name: str, table: Any, base: Path) -> LocalScene:
    from ..scene import load_labels, load_scene

    if not isinstance(table, dict):
        raise ValueError(f"scene '{name}' must be a table with mesh, labels, predicted_labels "
                         f"and dataset; got {table!r}")
    unknown = sorted(set(table) - _SCENE_KEYS)
    if unknown:
        raise ValueError(f"scene '{name}' has unknown key(s) {', '.join(unknown)}; expected "
                         f"{', '.join(sorted(_SCENE_KEYS))}")
    if "mesh" not in table:
        raise ValueError(f"scene '{name}' names no mesh file")

    def path(key: str) -> Path | None:
        value = table.get(key)
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            raise ValueError(f"scene '{name}': {key} must be a file path; got {value!r}")
        p = Path(value).expanduser()
        return p if p.is_absolute() else base / p

    mesh, labels, predicted = path("mesh"), path("labels"), path("predicted_labels")
    try:
        scene = load_scene(mesh, labels=labels)
        predicted_labels = (load_labels(predicted, scene.n_vertices)
                            if predicted is not None else None)
    except ValueError as exc:
        raise ValueError(f"scene '{name}': {exc}") from None
    dataset = table.get("dataset", "other")
    ref = SceneRef(
        id=_digest([("mesh", mesh), ("labels", labels), ("predicted_labels", predicted)]),
        dataset=dataset, name=name, has_predicted_labels=predicted is not None,
        categories=frozenset(scene.categories()),
        predicted_categories=(frozenset(int(i) for i in np.unique(predicted_labels) if i > 0)
                              if predicted_labels is not None else None))
    return LocalScene(name, dataset, mesh, labels, predicted, ref, scene, predicted_labels)


def read_experiment_file(path: str | Path) -> tuple[dict[str, Any], Path]:
    """The TOML's dict and its directory (relative paths are relative to it)."""
    p = Path(path)
    data = read_toml(p, "experiment file")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ValueError(f"experiment file {p} has unknown key(s) {', '.join(unknown)}; expected "
                         f"{', '.join(sorted(_TOP_KEYS))}")
    return data, p.resolve().parent


def request_body(data: dict[str, Any], scene_ids: dict[str, str]) -> dict[str, Any]:
    """The experiment in the service's request shape, scene names replaced by `scene_ids`."""
    runs = data.get("runs")
    if not isinstance(runs, list):
        raise ValueError(f"runs must be an array of tables [[runs]] with scene and prompts; "
                         f"got {runs!r}")
    body_runs = []
    for i, r in enumerate(runs):
        if not isinstance(r, dict) or set(r) - {"scene", "prompts"} or "scene" not in r:
            raise ValueError(f"run {i} must have exactly a scene name and prompts; got {r!r}")
        if r["scene"] not in scene_ids:
            raise ValueError(f"run {i} names scene {r['scene']!r}, which has no [scenes."
                             f"{r['scene']}] table")
        body_runs.append({"scene_id": scene_ids[r["scene"]], "prompts": r.get("prompts")})
    body: dict[str, Any] = {"name": data.get("name", ""), "runs": body_runs}
    for key in ("variants", "seeds", "iterations", "options"):
        if key in data:
            body[key] = data[key]
    return body


def used_scene_names(data: dict[str, Any]) -> list[str]:
    names: list[str] = []
    scenes = data.get("scenes") or {}
    if not isinstance(scenes, dict):
        raise ValueError(f"scenes must be tables [scenes.NAME]; got {scenes!r}")
    for r in data.get("runs") or []:
        name = r.get("scene") if isinstance(r, dict) else None
        if isinstance(name, str) and name in scenes and name not in names:
            names.append(name)
    return names


def load_experiment(path: str | Path) -> LocalExperiment:
    """Read and validate an experiment file, loading every scene its runs use."""
    data, base = read_experiment_file(path)
    scenes = {name: _load_scene(name, data["scenes"][name], base)
              for name in used_scene_names(data)}
    body = request_body(data, {name: s.ref.id for name, s in scenes.items()})
    spec = ExperimentSpec.from_dict(body, {s.ref.id: s.ref for s in scenes.values()})
    clip = data.get("clip")
    if clip is not None and not isinstance(clip, str):
        raise ValueError(f"clip must be a model id or directory; got {clip!r}")
    return LocalExperiment(Path(path), spec, scenes, clip)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "x"


def job_id(job: PlannedJob) -> str:
    """The job's name in DIR/runs/ and in the tables."""
    return f"r{job.run:02d}-{_slug(job.scene.label)}-{_slug(job.variant)}-s{job.seed}"


def finished_report(directory: Path, job: PlannedJob, model_id: str) -> dict | None:
    """The report of `job` if `directory` holds its finished result (same scene files, prompts,
    settings and model), else None."""
    try:
        report = json.loads((directory / REPORT_FILE).read_text(encoding="utf-8"))
        meta = json.loads((directory / JOB_FILE).read_text(encoding="utf-8"))
        read_report_scores(report)
    except (OSError, ValueError):
        return None
    if (meta.get("content_key") != job.content_key or report.get("settings") != job.settings_dict
            or report.get("model_id") != model_id):
        return None
    return report


@dataclass
class ExperimentOutcome:
    plan: ExperimentPlan
    records: list[JobRecord]
    rows: list[dict[str, Any]]
    ran: list[str]
    reused: list[str]
    failures: list[dict[str, Any]]


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def run_experiment(exp: LocalExperiment, out_dir: str | Path, clip, *,
                   max_jobs: int = DEFAULT_MAX_JOBS, quiet: bool = False,
                   log: Callable[[str], None] | None = None) -> ExperimentOutcome:
    """Run every job of `exp` not already finished in `out_dir` with the loaded CLIP `clip`,
    then write the tables and the picture. A failed job is recorded and the others go on."""
    from tqdm import tqdm

    from ..pipeline import run_to_directory
    from .plots import plot_table2

    log = log or (lambda msg: None)
    out = Path(out_dir)
    the_plan = plan(exp.spec, max_jobs)
    for s in the_plan.skipped:
        log(f"skipped variant '{s.variant}' on run {s.run}: {s.reason}")
    write_json(out / "experiment.json",
               {"experiment": exp.spec.to_dict(), "model_id": clip.model_id,
                "jobs": [dict(j.to_dict(), job_id=job_id(j)) for j in the_plan.jobs],
                "skipped": [s.to_dict() for s in the_plan.skipped]})
    records: list[JobRecord] = []
    ran: list[str] = []
    reused: list[str] = []
    failures: list[dict[str, Any]] = []
    overall = tqdm(total=len(the_plan.jobs), desc="experiment", unit="job", file=sys.stderr,
                   disable=quiet, position=0)
    try:
        for job in the_plan.jobs:
            jid = job_id(job)
            directory = out / "runs" / jid
            report = finished_report(directory, job, clip.model_id)
            if report is not None:
                reused.append(jid)
            else:
                local = exp.scenes[job.scene.label]
                total = job.settings.iterations * len(job.prompts)
                bar = tqdm(total=total, desc=jid, unit="it", file=sys.stderr, disable=quiet,
                           leave=False, position=1)
                try:
                    report = run_to_directory(local.for_mask(job.settings.mask),
                                              dict(job.prompts), job.settings, clip, directory,
                                              progress=lambda ev: bar.update(
                                                  0 if ev.starts_phase else 1))
                    write_json(directory / JOB_FILE,
                               dict(job.to_dict(), job_id=jid, model_id=clip.model_id))
                    ran.append(jid)
                except Exception as exc:  # noqa: BLE001 - one failed job must not stop the rest
                    failures.append({"job_id": jid, "run": job.run, "variant": job.variant,
                                     "seed": job.seed, "reason": _one_line(exc)})
                    log(f"job {jid} failed: {_one_line(exc)}")
                    report = None
                finally:
                    bar.close()
            if report is not None:
                records.append(job_record(job, jid, report, exp.spec.name))
            overall.update(1)
    finally:
        overall.close()
    rows = write_tables(out, exp.spec.name, records, the_plan.skipped, failures)
    if rows:
        plot_table2(rows, out / "table2.png", title=f"{exp.spec.name}: CLIP score per variant")
    return ExperimentOutcome(the_plan, records, rows, ran, reused, failures)
