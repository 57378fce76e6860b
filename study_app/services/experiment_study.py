"""A study made from an experiment (``POST /experiments/{id}/study``): its comparisons are the
experiment's variants against its base, its pairs the base's job and the variant's job of the
same run and seed (``server.experiments.cells.cell_pairs``), never a pair found by matching
settings across unrelated jobs.

An experiment has at most one study: the first call creates it, every later call returns it and
adds the pairs whose two jobs have succeeded since. A cell is one job, so a (comparison, run,
seed) is one pair however often the endpoint is called.

Such a study has catch trials unless the request says otherwise (``DEFAULT_CATCH_TRIALS``): a
study of an experiment is what a paper reports, and its participants are screened by them.
"""
from __future__ import annotations

from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from server.core.errors import Conflict, Invalid
from server.experiments.cells import CellPair, cell_pairs, cells, get_experiment
from server.core.models import Experiment
from server.core.storage import Storage
from study_app.models import Comparison, Pair, Study
from study_app.services.assets import asset_token
from study_app.services.pairs import prompt_text, validate_comparison
from study_app.services.studies import DEFAULT_CONSENT

#: Catch trials per group of a study made from an experiment when the request names none.
DEFAULT_CATCH_TRIALS = 2


def _ready(pair: CellPair, storage: Storage) -> bool:
    """Both jobs succeeded and both results are in storage."""
    for cell in (pair.a, pair.b):
        if cell.job.status != "succeeded":
            return False
        obj = storage.result_key(cell.job.result_dir)
        if obj is None or not storage.exists(obj):
            return False
    return True


def _new_study(session: Session, experiment: Experiment, pairs: list[CellPair],
               body: Any) -> Study:
    comps: dict[str, Comparison] = {}
    for p in pairs:
        if p.comparison in comps:
            continue
        try:
            a, b = validate_comparison(p.setting_a, p.setting_b)
        except Invalid as exc:
            raise Invalid(f"comparison {p.comparison!r}: {exc.detail}") from exc
        comps[p.comparison] = Comparison(position=len(comps), name=p.comparison, setting_a=a,
                                         setting_b=b)
    if not comps:
        raise Invalid("the experiment has a single variant: a study needs a variant to compare "
                      "with the base")
    catch_trials = (body.catch_trials if "catch_trials" in body.model_fields_set
                    else DEFAULT_CATCH_TRIALS)
    return Study(
        name=body.name or experiment.name, title=body.title,
        consent_text=body.consent_text or DEFAULT_CONSENT, group_size=body.group_size,
        groups_per_participant=body.groups_per_participant, catch_trials=catch_trials,
        exclusion_enabled=body.exclusion.enabled,
        max_catch_failure_rate=body.exclusion.max_catch_failure_rate,
        completion_code=body.completion_code, comparisons=list(comps.values()))


def _add_pairs(session: Session, study: Study, pairs: list[CellPair],
               storage: Storage) -> dict[str, int]:
    by_name = {c.name: c for c in study.comparisons}
    added = {c.name: 0 for c in study.comparisons}
    for p in pairs:
        comp = by_name.get(p.comparison)
        if comp is None or not _ready(p, storage):
            continue
        ja, jb = p.a.job, p.b.job
        exists = session.scalar(select(Pair.id).where(
            Pair.comparison_id == comp.id, Pair.job_a_id == ja.id, Pair.job_b_id == jb.id))
        if exists is not None:
            continue
        session.add(Pair(
            study_id=study.id, comparison_id=comp.id, scene_id=ja.scene_id, job_a_id=ja.id,
            job_b_id=jb.id, prompt=prompt_text(ja.prompts),
            asset_original=asset_token(session, study, scene_id=ja.scene_id),
            asset_a=asset_token(session, study, job_id=ja.id),
            asset_b=asset_token(session, study, job_id=jb.id)))
        session.flush()
        added[comp.name] += 1
    return added


def study_from_experiment(session: Session, storage: Storage, experiment_id: str,
                          body: Any) -> tuple[Study, dict[str, int], bool]:
    """(the experiment's study, pairs added per comparison, created now)."""
    experiment = get_experiment(session, experiment_id)
    _, _, found = cells(session, experiment)
    pairs = cell_pairs(found)
    created = False
    study = session.get(Study, experiment.study_id) if experiment.study_id else None
    if study is None:
        study = _new_study(session, experiment, pairs, body)
        session.add(study)
        session.flush()
        # The conditional UPDATE makes one of two simultaneous first calls the creator.
        res = session.execute(update(Experiment).where(Experiment.id == experiment.id,
                                                       Experiment.study_id.is_(None))
                              .values(study_id=study.id))
        if res.rowcount != 1:
            session.rollback()
            experiment = get_experiment(session, experiment_id)
            study = session.get(Study, experiment.study_id)
            if study is None:
                raise Conflict("the experiment's study is being created; try again")
        else:
            created = True
    added = _add_pairs(session, study, pairs, storage)
    session.commit()
    return study, added, created
