"""Taking part: participant codes, enrolment, drawing groups of trials, recording choices."""
from __future__ import annotations

import random
import secrets
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core.db import utcnow
from server.core.errors import Conflict, Invalid, NotFound
from study_app import assignment
from study_app.models import Choice, Group, Pair, Participant, Study, Trial, new_token

CODE_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"  # no 0/O, 1/I


def _random_code(n: int = 10) -> str:
    raw = "".join(secrets.choice(CODE_ALPHABET) for _ in range(n))
    return f"{raw[:5]}-{raw[5:]}" if n == 10 else raw


def normalise_code(code: str) -> str:
    raw = "".join(ch for ch in (code or "").upper() if ch.isalnum())
    return f"{raw[:5]}-{raw[5:]}" if len(raw) == 10 else raw


def find_participant(session: Session, study: Study, code: str | None) -> Participant | None:
    if not code:
        return None
    return session.scalar(select(Participant).where(
        Participant.study_id == study.id, Participant.code == normalise_code(code)))


def find_external(session: Session, study: Study, external_id: str | None) -> Participant | None:
    if not external_id:
        return None
    return session.scalar(select(Participant).where(
        Participant.study_id == study.id, Participant.external_id == external_id))


def enrol(session: Session, study: Study, external_id: str | None = None,
          user_agent: str | None = None) -> Participant:
    """A new consenting participant (or the existing one with this external id)."""
    if external_id is not None:
        external_id = external_id.strip()
        if not external_id or len(external_id) > 255:
            raise Invalid("the participant id in the link must be 1 to 255 characters")
        existing = find_external(session, study, external_id)
        if existing is not None:
            return existing
    for _ in range(5):
        p = Participant(study_id=study.id, code=_random_code(), external_id=external_id,
                        completion_code=study.completion_code or _random_code(8),
                        user_agent=(user_agent or "")[:512] or None)
        session.add(p)
        try:
            session.commit()
            return p
        except IntegrityError:
            session.rollback()
            if external_id is not None:
                existing = find_external(session, study, external_id)
                if existing is not None:
                    return existing
    raise Conflict("could not allocate a participant code, please retry")  # pragma: no cover


# --- groups and trials ----------------------------------------------------------------------------
@dataclass
class State:
    kind: str                   # "trial" | "break" | "done" | "empty" (no pair in the study yet)
    trial: Trial | None = None
    group: Group | None = None
    position: int = 0           # 1-based position of the trial in its group
    group_trials: int = 0


def _latest_group(session: Session, participant: Participant) -> Group | None:
    return session.scalar(select(Group).where(Group.participant_id == participant.id)
                          .order_by(Group.index.desc()).limit(1))


def _open_trial(session: Session, group: Group) -> Trial | None:
    return session.scalar(
        select(Trial).outerjoin(Choice, Choice.trial_id == Trial.id)
        .where(Trial.group_id == group.id, Choice.id.is_(None))
        .order_by(Trial.position).limit(1))


def _seen_pairs(session: Session, participant: Participant) -> set[int]:
    return set(session.scalars(select(Trial.pair_id).where(
        Trial.participant_id == participant.id, Trial.is_catch.is_(False))).all())


def _pairs_left(session: Session, study: Study, participant: Participant) -> int:
    total = session.scalar(select(func.count()).select_from(Pair).where(Pair.study_id == study.id))
    return int(total or 0) - len(_seen_pairs(session, participant))


def draw_next_group(session: Session, study: Study, participant: Participant,
                    rng: random.Random | None = None) -> Group | None:
    """Give the participant their next group (None when they have no group left).

    Serialised per study: the first statement of the transaction is an UPDATE of the study row,
    which holds a row lock on PostgreSQL and the write lock on SQLite until the commit, so the
    assignment counters are read and bumped by one participant at a time. Idempotent: when the
    latest group still has open trials, that group is returned and nothing is drawn.
    """
    rng = rng or random.SystemRandom()
    session.commit()  # end any read transaction: the lock must be the first statement
    session.execute(update(Study).where(Study.id == study.id)
                    .values(draw_seq=Study.draw_seq + 1))
    try:
        latest = _latest_group(session, participant)
        if latest is not None and _open_trial(session, latest) is not None:
            session.commit()
            return latest
        done = latest.index if latest else 0
        if done >= study.groups_per_participant:
            session.commit()
            return None
        rows = session.execute(select(Pair.id, Pair.assigned_count)
                               .where(Pair.study_id == study.id)).all()
        counts = {pid: c for pid, c in rows}
        drawn = assignment.draw_group(counts, _seen_pairs(session, participant),
                                      study.group_size, rng, catch_pool=sorted(counts),
                                      catch_trials=study.catch_trials)
        if not drawn:
            session.commit()
            return None
        group = Group(participant_id=participant.id, index=done + 1, size=len(drawn))
        session.add(group)
        session.flush()
        for pos, t in enumerate(drawn, 1):
            session.add(Trial(token=new_token(), group_id=group.id, participant_id=participant.id,
                              position=pos, pair_id=t.pair, is_catch=t.is_catch,
                              a_on_left=t.a_on_left))
        regular = [t.pair for t in drawn if not t.is_catch]
        if regular:
            session.execute(update(Pair).where(Pair.id.in_(regular))
                            .values(assigned_count=Pair.assigned_count + 1))
        session.commit()
        return group
    except IntegrityError:
        session.rollback()
        return _latest_group(session, participant)
    except BaseException:
        session.rollback()
        raise


def state(session: Session, study: Study, participant: Participant,
          rng: random.Random | None = None) -> State:
    """Where the participant stands: an open trial, a break between groups, or done."""
    group = _latest_group(session, participant)
    if group is None:
        group = draw_next_group(session, study, participant, rng)
        if group is None:  # the study has no pair yet: nothing to do, and not "finished"
            return State("empty")
    trial = _open_trial(session, group)
    if trial is not None:
        return State("trial", trial, group, trial.position, group.size)
    if group.index >= study.groups_per_participant or _pairs_left(session, study, participant) <= 0:
        return _finish(session, participant, group)
    return State("break", None, group, group.size, group.size)


def _finish(session: Session, participant: Participant, group: Group | None = None) -> State:
    if participant.finished_at is None:
        participant.finished_at = utcnow()
        session.commit()
    return State("done", None, group)


def mark_shown(session: Session, trial: Trial) -> None:
    if trial.first_shown_at is None:
        trial.first_shown_at = utcnow()
        session.commit()


def trial_view(session: Session, study: Study, trial: Trial) -> dict[str, Any]:
    """What the trial page needs: opaque asset tokens per viewport and the prompt."""
    pair = session.get(Pair, trial.pair_id)
    if trial.is_catch:
        a, b = pair.asset_a, pair.asset_original
    else:
        a, b = pair.asset_a, pair.asset_b
    left, right = (a, b) if trial.a_on_left else (b, a)
    return {"original": pair.asset_original, "left": left, "right": right, "prompt": pair.prompt}


def record_choice(session: Session, participant: Participant, trial_token: str, side: str,
                  response_ms: int | None) -> tuple[Choice, bool]:
    """Store the participant's choice for one of *their* trials, once.

    Returns ``(choice, created)``; a repeated post (double click, resubmit, retry) returns the
    stored choice with ``created=False`` and changes nothing. A trial token that is unknown or
    belongs to someone else is a ``NotFound`` (the same answer in both cases).
    """
    if side not in ("left", "right"):
        raise Invalid("side must be 'left' or 'right'")
    if response_ms is not None and not (0 <= response_ms <= 7 * 24 * 3600 * 1000):
        raise Invalid("response_ms must be between 0 and one week")
    trial = session.scalar(select(Trial).where(Trial.token == trial_token,
                                               Trial.participant_id == participant.id))
    if trial is None:
        raise NotFound("no such trial for this participant")
    existing = session.scalar(select(Choice).where(Choice.trial_id == trial.id))
    if existing is not None:
        return existing, False
    if response_ms is None and trial.first_shown_at is not None:
        response_ms = int((utcnow() - trial.first_shown_at).total_seconds() * 1000)
    chose_a = (side == "left") == trial.a_on_left
    choice = Choice(trial_id=trial.id, participant_id=participant.id, side=side,
                    chose_a=chose_a, response_ms=response_ms)
    session.add(choice)
    try:
        session.commit()
        return choice, True
    except IntegrityError:
        session.rollback()
        existing = session.scalar(select(Choice).where(Choice.trial_id == trial.id))
        if existing is None:  # pragma: no cover - a different integrity problem
            raise
        return existing, False
