"""A study's design: create it from a validated request, find it, describe it."""
from __future__ import annotations

from collections import defaultdict
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from server.core.errors import Conflict, Invalid, NotFound
from server.core.models import Scene
from server.core.storage import Storage
from study_app.models import (Asset, Choice, Comparison, Group, Pair, Participant, Study,
                              Trial)
from study_app.services.pairs import add_pairs, design_report, validate_comparison
from study_app.services.results import participant_quality

DEFAULT_CONSENT = (
    "You are invited to take part in a study on how people judge colours and materials of 3D "
    "rooms. In each trial you see an original room and two edited versions of it, together with "
    "a short description. Look at the rooms (you can turn, zoom and move every view) "
    "and choose the version that fits the description better. There are no right or wrong "
    "answers. We record your choices, how long each one took and an anonymous participant code; "
    "nothing else about you. You may stop at any time; the data collected until then may be "
    "used. By clicking \u201cI agree\u201d you confirm that you are at least 18 years old and "
    "agree to take part."
)


def create_study(session: Session, spec: Any, storage: Storage,
                 dry_run: bool = False) -> tuple[Study, dict[str, int]]:
    """Create a study from a validated ``StudyCreate``; pairs are gathered at once.

    ``dry_run``: everything is built and checked but left uncommitted; the caller describes the
    study (``study_detail``, ``pairs.design_report``) and then rolls back (``dry_run_study``).
    """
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
        lease_minutes=spec.lease_minutes, platform=spec.platform,
        completion_url=spec.completion_url, return_url=spec.return_url, status=spec.status,
        researcher_contact=spec.researcher_contact,
    )
    session.add(study)
    session.flush()
    added = add_pairs(session, study, storage)
    if sum(added.values()) == 0 and not spec.allow_empty and not dry_run:
        session.rollback()
        raise Invalid(
            "no pairs found for any comparison: a pair needs two succeeded jobs on the same "
            "scene with the same prompts whose settings differ only in the compared key(s) "
            "(set allow_empty to create the study anyway and add pairs later)")
    if not dry_run:
        session.commit()
    return study, added


def dry_run_study(session: Session, spec: Any, storage: Storage) -> dict[str, Any]:
    """The study ``create_study`` would make, described, with nothing stored."""
    try:
        study, added = create_study(session, spec, storage, dry_run=True)
        out = {**study_detail(session, study), "pairs_added": added,
               "design": design_report(session, study, storage), "dry_run": True}
        for key in ("id", "participant_url", "created_at"):
            out[key] = None
        if sum(added.values()) == 0 and not spec.allow_empty:
            out["design"]["warnings"].insert(
                0, "no pairs found for any comparison: creating this study is refused unless "
                   "allow_empty is set")
        return out
    finally:
        session.rollback()


STATUSES = ("open", "paused", "closed")


def set_status(session: Session, study: Study, status: str) -> Study:
    if status not in STATUSES:
        raise Invalid(f"status must be one of {', '.join(STATUSES)}, got {status!r}")
    if study.status == "closed" and status != "closed":
        raise Conflict("a closed study cannot be reopened: create a new one")
    study.status = status
    session.commit()
    return study


def participants_started(session: Session, study: Study) -> int:
    """Participants (previews aside) who have been handed trials: from then on the design is
    fixed, since their groups were drawn under it."""
    return int(session.scalar(
        select(func.count(func.distinct(Group.participant_id)))
        .join(Participant, Group.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Participant.is_preview.is_(False))) or 0)


def update_design(session: Session, study: Study, changes: dict[str, Any],
                  anytime: dict[str, Any] | None = None) -> Study:
    """Change the design settings (``changes``, validated by ``StudyUpdate``: what participants
    meet) while no participant has started trials, a ``Conflict`` naming how many have, after;
    ``anytime`` (the name, the exclusion rule) changes whenever the study is not closed. A
    consent alone does not fix the design: the first group is drawn when the participant
    opens their first trial, under the settings of that moment."""
    from study_app.schemas import DESIGN_FIELDS

    unknown = set(changes) - set(DESIGN_FIELDS)
    if unknown:
        raise Invalid(f"these settings cannot be changed: {', '.join(sorted(unknown))}")
    if study.status == "closed":
        raise Conflict("this study is closed: its settings cannot change any more")
    if changes:
        started = participants_started(session, study)
        if started:
            raise Conflict(
                f"{', '.join(sorted(changes))} can only change before the first participant "
                f"starts trials, and {started} participant"
                f"{' has' if started == 1 else 's have'} started: create a new study to use "
                "other settings")
    for key, value in {**changes, **(anytime or {})}.items():
        if key == "consent_text" and value is None:
            value = DEFAULT_CONSENT
        setattr(study, key, value)
    session.commit()
    return study


def delete_study(session: Session, study: Study, storage: Storage) -> None:
    """Remove a study nobody has answered yet (an admin's preview answers do not count), with its
    cached viewer meshes. Rows go in one transaction, children first, so the references that
    protect jobs and scenes from deletion never see a half-deleted study."""
    answered = session.scalar(
        select(func.count(Choice.id)).join(Participant, Choice.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Participant.is_preview.is_(False))) or 0
    if answered:
        raise Conflict(f"the study has {answered} choice(s): it can be closed, not deleted")
    tokens = list(session.scalars(select(Asset.token).where(Asset.study_id == study.id)).all())
    people = select(Participant.id).where(Participant.study_id == study.id)
    session.execute(delete(Choice).where(Choice.participant_id.in_(people)))
    session.execute(delete(Trial).where(Trial.participant_id.in_(people)))
    session.execute(delete(Group).where(Group.participant_id.in_(people)))
    session.execute(delete(Participant).where(Participant.study_id == study.id))
    session.execute(delete(Pair).where(Pair.study_id == study.id))
    session.execute(delete(Asset).where(Asset.study_id == study.id))
    session.execute(delete(Comparison).where(Comparison.study_id == study.id))
    session.execute(delete(Study).where(Study.id == study.id))
    session.commit()
    session.expunge_all()
    for token in tokens:
        storage.delete(storage.viewer_mesh_key(token))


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
        .where(Participant.study_id == study.id, Participant.is_preview.is_(False),
               Trial.is_catch.is_(False))
        .group_by(Trial.pair_id)).all())
    pairs = session.execute(select(Pair, Scene.dataset).join(Scene, Pair.scene_id == Scene.id)
                            .where(Pair.study_id == study.id).order_by(Pair.id)).all()
    comp_names = {c.id: c.name for c in study.comparisons}
    per_comp: dict[str, int] = defaultdict(int)
    for p, _ in pairs:
        per_comp[comp_names[p.comparison_id]] += 1
    quality = participant_quality(session, study)
    total_choices = session.scalar(
        select(func.count(Choice.id)).join(Participant, Choice.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Participant.is_preview.is_(False))) or 0
    return {
        **study_summary(study),
        "comparisons": [{"name": c.name, "setting_a": c.setting_a, "setting_b": c.setting_b,
                         "pairs": per_comp.get(c.name, 0)} for c in study.comparisons],
        "pairs": [{"id": p.id, "comparison": comp_names[p.comparison_id], "scene": p.scene_id,
                   "dataset": ds, "prompt": p.prompt, "job_a": p.job_a_id, "job_b": p.job_b_id,
                   "assigned": p.assigned_count, "judged": int(judged.get(p.id, 0))}
                  for p, ds in pairs],
        "participants": quality,
        "counts": counts(session, study, quality),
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
        "status": study.status, "lease_minutes": study.lease_minutes,
        "platform": study.platform, "completion_url": study.completion_url,
        "return_url": study.return_url,
        "researcher_contact": study.researcher_contact,
        "consent_text": study.consent_text,
        "preview_url": f"/study/{study.id}?preview=1",
        "participant_url": f"/study/{study.id}",
        "created_at": study.created_at.isoformat() if study.created_at else None,
    }


def all_studies(session: Session) -> list[Study]:
    """Every study, oldest first."""
    return list(session.scalars(select(Study).order_by(Study.created_at)).all())


def counts(session: Session, study: Study, quality: list[dict[str, Any]]) -> dict[str, Any]:
    """Participants and choices counted and left out, and why (the study's exclusion applied)."""
    previews = session.execute(
        select(func.count(func.distinct(Participant.id)), func.count(Choice.id))
        .outerjoin(Choice, Choice.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Participant.is_preview.is_(True))).one()
    excluded = [q for q in quality if q["excluded"]]
    answered = sum(q["answered"] for q in quality)
    catch = sum(q["catch_trials"] for q in quality)
    left_out = sum(q["answered"] - q["catch_trials"] for q in excluded)
    return {
        "participants": {
            "total": len(quality), "counted": len(quality) - len(excluded),
            "excluded": len(excluded),
            "excluded_catch_trials": sum(q["excluded_by"] == "catch trials" for q in excluded),
            "excluded_by_admin": sum(q["excluded_by"] == "admin" for q in excluded),
            "incomplete": sum(not q["finished"] for q in quality),
            "practice_done": sum(q["practice_done"] for q in quality),
            "no_webgl": sum(q["no_webgl"] for q in quality),
            "previews": int(previews[0]),
        },
        "choices": {
            "total": answered, "catch": catch, "excluded": left_out,
            "counted": answered - catch - left_out, "previews": int(previews[1]),
        },
    }


def expected_minutes(session: Session, study: Study) -> int:
    """How long taking part takes: the participant's trials times the median time per trial so
    far (``DEFAULT_TRIAL_SECONDS`` until ``MIN_TIMED_CHOICES`` choices were timed), plus the
    instructions and the practice."""
    from study_app.services.participation import groups_for

    times = sorted(session.scalars(
        select(Choice.response_ms).join(Participant, Choice.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Participant.is_preview.is_(False),
               Choice.response_ms.is_not(None))).all())
    seconds = (times[len(times) // 2] / 1000 if len(times) >= MIN_TIMED_CHOICES
               else DEFAULT_TRIAL_SECONDS)
    pairs = int(session.scalar(select(func.count(Pair.id)).where(Pair.study_id == study.id)) or 0)
    groups = groups_for(session, study)
    trials = min(pairs, groups * study.group_size) + groups * study.catch_trials
    return max(1, round((trials * seconds + INTRO_SECONDS) / 60))


DEFAULT_TRIAL_SECONDS = 20.0
MIN_TIMED_CHOICES = 20
INTRO_SECONDS = 120.0


def set_exclusion(session: Session, study: Study, code: str, excluded: bool | None) -> Participant:
    """The admin's decision on one participant: excluded (True), included (False), or back to
    the catch-trial rule (None). Recorded on the participant; every table and export follows."""
    from study_app.services.participation import find_participant

    participant = find_participant(session, study, code)
    if participant is None or participant.is_preview:
        raise NotFound(f"no participant {code!r} in this study")
    participant.excluded_by_admin = excluded
    session.commit()
    return participant
