"""A study's design: create it from a validated request, find it, describe it."""
from __future__ import annotations

from collections import defaultdict
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.core.errors import Invalid, NotFound
from server.core.models import Scene
from server.core.storage import Storage
from study_app.models import Choice, Comparison, Pair, Participant, Study, Trial
from study_app.services.pairs import add_pairs, validate_comparison
from study_app.services.results import participant_quality

DEFAULT_CONSENT = (
    "You are invited to take part in a study on how people judge colours and materials of 3D "
    "rooms. In each trial you see an original room and two edited versions of it, together with "
    "a short description. Look at the rooms (drag to orbit, scroll to zoom, right-drag to pan) "
    "and choose the version that fits the description better. There are no right or wrong "
    "answers. We record your choices, how long each one took and an anonymous participant code; "
    "nothing else about you. You may stop at any time; the data collected until then may be "
    "used. By clicking \u201cI agree\u201d you confirm that you are at least 18 years old and "
    "agree to take part."
)


def create_study(session: Session, spec: Any, storage: Storage) -> tuple[Study, dict[str, int]]:
    """Create a study from a validated ``StudyCreate``; pairs are gathered at once."""
    names = [c.name for c in spec.comparisons]
    if len(set(names)) != len(names):
        raise Invalid("comparison names must be unique within a study")
    comps = []
    for i, c in enumerate(spec.comparisons):
        try:
            a, b = validate_comparison(c.setting_a, c.setting_b)
        except Invalid as exc:
            raise Invalid(f"comparison {c.name!r}: {exc.detail}") from exc
        comps.append(Comparison(position=i, name=c.name, setting_a=a, setting_b=b))
    study = Study(
        name=spec.name, title=spec.title, consent_text=spec.consent_text or DEFAULT_CONSENT,
        group_size=spec.group_size, groups_per_participant=spec.groups_per_participant,
        catch_trials=spec.catch_trials, exclusion_enabled=spec.exclusion.enabled,
        max_catch_failure_rate=spec.exclusion.max_catch_failure_rate,
        completion_code=spec.completion_code, comparisons=comps,
    )
    session.add(study)
    session.flush()
    added = add_pairs(session, study, storage)
    if sum(added.values()) == 0 and not spec.allow_empty:
        session.rollback()
        raise Invalid(
            "no pairs found for any comparison: a pair needs two succeeded jobs on the same "
            "scene with the same prompts whose settings differ only in the compared key(s) "
            "(set allow_empty to create the study anyway and add pairs later)")
    session.commit()
    return study, added


def get_study(session: Session, study_id: str) -> Study:
    study = session.get(Study, study_id) if len(study_id) <= 36 else None
    if study is None:
        raise NotFound("no such study")
    return study


def study_detail(session: Session, study: Study) -> dict[str, Any]:
    """``GET /studies/{id}``: settings, comparisons, pairs, participants and choices so far."""
    judged = dict(session.execute(
        select(Trial.pair_id, func.count(Choice.id)).join(Choice, Choice.trial_id == Trial.id)
        .join(Participant, Trial.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Trial.is_catch.is_(False))
        .group_by(Trial.pair_id)).all())
    pairs = session.execute(select(Pair, Scene.dataset).join(Scene, Pair.scene_id == Scene.id)
                            .where(Pair.study_id == study.id).order_by(Pair.id)).all()
    comp_names = {c.id: c.name for c in study.comparisons}
    per_comp: dict[str, int] = defaultdict(int)
    for p, _ in pairs:
        per_comp[comp_names[p.comparison_id]] += 1
    total_choices = session.scalar(
        select(func.count(Choice.id)).join(Participant, Choice.participant_id == Participant.id)
        .where(Participant.study_id == study.id)) or 0
    return {
        **study_summary(study),
        "comparisons": [{"name": c.name, "setting_a": c.setting_a, "setting_b": c.setting_b,
                         "pairs": per_comp.get(c.name, 0)} for c in study.comparisons],
        "pairs": [{"id": p.id, "comparison": comp_names[p.comparison_id], "scene": p.scene_id,
                   "dataset": ds, "prompt": p.prompt, "job_a": p.job_a_id, "job_b": p.job_b_id,
                   "assigned": p.assigned_count, "judged": int(judged.get(p.id, 0))}
                  for p, ds in pairs],
        "participants": participant_quality(session, study),
        "choices": int(total_choices),
        "choices_by_comparison": {c.name: sum(int(judged.get(p.id, 0)) for p, _ in pairs
                                              if p.comparison_id == c.id)
                                  for c in study.comparisons},
    }


def study_summary(study: Study) -> dict[str, Any]:
    return {
        "id": study.id, "name": study.name, "title": study.title,
        "group_size": study.group_size, "groups_per_participant": study.groups_per_participant,
        "catch_trials": study.catch_trials,
        "exclusion": {"enabled": study.exclusion_enabled,
                      "max_catch_failure_rate": study.max_catch_failure_rate},
        "completion_code": study.completion_code,
        "participant_url": f"/study/{study.id}",
        "created_at": study.created_at.isoformat() if study.created_at else None,
    }
