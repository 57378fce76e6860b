"""An experiment's cells read back as ``lasst.experiments`` planned jobs, with their job rows.

Used by this domain (status, tables) and by the study domain, whose study of an experiment pairs its
cells (``study_app -> server.experiments`` is a declared edge of the import layers). The stored
request is expanded again with ``lasst.experiments.plan`` (deterministic), so a cell's scene,
prompts and settings are what the library computes, never a second copy of its rules; the
``experiment_jobs`` rows say which job holds each cell.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from lasst.experiments import (ComparisonPair, ExperimentPlan, ExperimentSpec, PlannedJob, SceneRef,
                               comparison_pairs, plan)

from server.core.errors import not_found
from server.core.models import Experiment, ExperimentJob, Job, Scene
from server.core.schemas import JobStored, SceneStored


def scene_ref(scene: SceneStored) -> SceneRef:
    """What an experiment knows of a stored scene: its id, dataset, name and label sets."""
    return SceneRef(
        id=scene.id, dataset=scene.dataset, name=scene.name,
        has_predicted_labels=scene.predicted_labels_path is not None,
        categories=frozenset(c.id for c in scene.categories),
        predicted_categories=(frozenset(c.id for c in scene.predicted_categories)
                              if scene.predicted_labels_path is not None
                              and scene.predicted_categories is not None else None))


def scene_refs(session: Session, scene_ids: set[str]) -> dict[str, SceneRef]:
    """The refs of the stored scenes among ``scene_ids`` (unknown ids are left out)."""
    ids = [s for s in scene_ids if isinstance(s, str) and len(s) <= 36]
    rows = session.scalars(select(Scene).where(Scene.id.in_(ids))).all() if ids else []
    return {r.id: scene_ref(SceneStored.model_validate(r)) for r in rows}


def get_experiment(session: Session, experiment_id: str) -> Experiment:
    row = session.get(Experiment, experiment_id) if len(experiment_id) <= 36 else None
    if row is None:
        raise not_found("experiment", experiment_id)
    session.refresh(row)
    return row


def stored_plan(session: Session, experiment: Experiment) -> tuple[ExperimentSpec, ExperimentPlan]:
    """The experiment's spec and plan, expanded again from its stored request."""
    body = experiment.spec
    refs = scene_refs(session, {r["scene_id"] for r in body.get("runs", [])})
    spec = ExperimentSpec.from_dict(body, refs)
    return spec, plan(spec, max_jobs=sys.maxsize)


@dataclass(frozen=True)
class Cell:
    """One job of an experiment: what lasst planned and the job row that holds it."""

    planned: PlannedJob
    job: JobStored
    reused: bool


def cells(session: Session, experiment: Experiment) -> tuple[ExperimentSpec, ExperimentPlan,
                                                              list[Cell]]:
    """Every cell of ``experiment`` in plan order (run, variant, seed) with its job's row."""
    spec, the_plan = stored_plan(session, experiment)
    rows = session.execute(
        select(ExperimentJob, Job).join(Job, ExperimentJob.job_id == Job.id)
        .where(ExperimentJob.experiment_id == experiment.id)).all()
    by_cell = {(link.run, link.variant, link.seed): (link, job) for link, job in rows}
    out = []
    for planned in the_plan.jobs:
        found = by_cell.get((planned.run, planned.variant, planned.seed))
        if found is None:
            continue
        link, job = found
        out.append(Cell(planned, JobStored.model_validate(job), bool(link.reused)))
    return spec, the_plan, out


@dataclass(frozen=True)
class CellPair:
    """A study pair of an experiment: the base's cell (A) and a variant's (B), same run and seed,
    with the compared settings (the keys where the two differ, A's and B's values)."""

    comparison: str
    run: int
    seed: int
    a: Cell
    b: Cell
    setting_a: dict[str, Any]
    setting_b: dict[str, Any]


def compared_settings(a: PlannedJob, b: PlannedJob) -> tuple[dict[str, Any], dict[str, Any]]:
    sa, sb = a.settings_dict, b.settings_dict
    keys = sorted(k for k in sa if sa[k] != sb.get(k))
    return {k: sa[k] for k in keys}, {k: sb[k] for k in keys}


def cell_pairs(experiment_cells: list[Cell]) -> list[CellPair]:
    """Each variant's cell against the base's of the same run and seed
    (``lasst.experiments.comparison_pairs``), whatever the jobs' status."""
    by_planned = {(c.planned.run, c.planned.variant, c.planned.seed): c for c in experiment_cells}
    out = []
    pair: ComparisonPair
    for pair in comparison_pairs(c.planned for c in experiment_cells):
        a = by_planned[(pair.a.run, pair.a.variant, pair.a.seed)]
        b = by_planned[(pair.b.run, pair.b.variant, pair.b.seed)]
        setting_a, setting_b = compared_settings(pair.a, pair.b)
        out.append(CellPair(pair.comparison, pair.run, pair.seed, a, b, setting_a, setting_b))
    return out
