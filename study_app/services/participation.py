"""Taking part: participant codes, enrolment, drawing groups of trials, recording choices."""
from __future__ import annotations

import datetime as dt
import hashlib
import random
import secrets
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.core.db import utcnow
from server.core.errors import Conflict, Gone, Invalid, NotFound, ServiceError, Unavailable
from server.core.models import Job, MethodResult
from study_app import assignment
from study_app.services import design
from study_app.models import Choice, Group, Pair, Participant, Study, Trial, new_token
from study_app.services.pairs import plain_description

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


@dataclass(frozen=True)
class EnrolLimits:
    """At most ``per_address`` enrolments from one client address and ``per_study`` in all, per
    study and per ``window_s`` seconds (from ``server.core.settings.Settings``)."""

    per_address: int
    per_study: int
    window_s: int

    @classmethod
    def from_settings(cls, settings: Any) -> "EnrolLimits":
        return cls(settings.study_enrol_per_address, settings.study_enrol_per_study,
                   settings.study_enrol_window_s)


def address_key(study: Study, address: str | None) -> str | None:
    """A per-study hash of a client address: enough to count, never the address itself."""
    if not address:
        return None
    return hashlib.sha256(f"{study.id}|{address}".encode()).hexdigest()[:32]


def _clean_id(value: str | None, what: str) -> str | None:
    if value is None:
        return None
    value = value.strip()
    if not value:
        return None
    if len(value) > 255:
        raise Invalid(f"the {what} in the link must be at most 255 characters, got {len(value)}")
    return value


def check_open(study: Study) -> None:
    if study.status == "paused":
        raise Unavailable("this study is paused at the moment; please come back later")
    if study.status == "closed":
        raise Gone("this study is closed and takes no more answers")


def enrol(session: Session, study: Study, external_id: str | None = None,
          user_agent: str | None = None, *, platform_study_id: str | None = None,
          platform_session_id: str | None = None, address: str | None = None,
          limits: EnrolLimits | None = None, preview: bool = False,
          new_only: bool = False) -> Participant:
    """A new consenting participant (or the existing one with this external id).

    ``new_only``: an external id that is already taken (also by a concurrent enrolment) is a
    ``Conflict`` instead: the participant pages then ask for the participant code, since a
    ``pid`` alone must not hand out someone else's participation.

    The enrolment takes the study's row lock first (as group draws do), so the counts of the
    rate limit and the insert happen one at a time: a flood of consents creates at most the
    limit, then answers 429.
    """
    if not preview:
        check_open(study)
    external_id = _clean_id(external_id, "participant id")
    platform_study_id = _clean_id(platform_study_id, "study id")
    platform_session_id = _clean_id(platform_session_id, "session id")
    if external_id is not None:
        existing = find_external(session, study, external_id)
        if existing is not None:
            return _existing(existing, new_only)
    key = address_key(study, address)
    for _ in range(5):
        session.commit()  # the lock must be the first statement of the transaction
        session.execute(update(Study).where(Study.id == study.id)
                        .values(draw_seq=Study.draw_seq + 1))
        if limits is not None and not preview:
            since = utcnow() - dt.timedelta(seconds=limits.window_s)
            recent = select(func.count(Participant.id)).where(
                Participant.study_id == study.id, Participant.consented_at >= since,
                Participant.is_preview.is_(False))
            if (session.scalar(recent) or 0) >= limits.per_study:
                session.rollback()
                raise ServiceError("this study takes no more participants right now; please "
                                   "try again later", status_code=429)
            if key is not None and (session.scalar(
                    recent.where(Participant.enrol_address == key)) or 0) >= limits.per_address:
                session.rollback()
                raise ServiceError("too many enrolments from this address; please try again "
                                   "later", status_code=429)
        p = Participant(study_id=study.id, code=_random_code(), external_id=external_id,
                        completion_code=study.completion_code or _random_code(8),
                        user_agent=(user_agent or "")[:512] or None,
                        platform_study_id=platform_study_id,
                        platform_session_id=platform_session_id, is_preview=preview,
                        enrol_address=key)
        session.add(p)
        try:
            session.commit()
            return p
        except IntegrityError:
            session.rollback()
            if external_id is not None:
                existing = find_external(session, study, external_id)
                if existing is not None:
                    return _existing(existing, new_only)
    raise Conflict("could not allocate a participant code, please retry")  # pragma: no cover


class ExternalIdTaken(Conflict):
    """The participant id of the link belongs to someone who already enrolled."""


def _existing(participant: Participant, new_only: bool) -> Participant:
    if new_only:
        raise ExternalIdTaken("this participant id has already started: enter the participant code")
    return participant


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


def lease_expired(group: Group, now: dt.datetime | None = None) -> bool:
    return group.lease_expires_at is not None and group.lease_expires_at <= (now or utcnow())


def _open_trial(session: Session, group: Group) -> Trial | None:
    """The group's first unanswered trial; none once the lease ran out (its pairs went back)."""
    if lease_expired(group):
        return None
    return session.scalar(
        select(Trial).outerjoin(Choice, Choice.trial_id == Trial.id)
        .where(Trial.group_id == group.id, Choice.id.is_(None))
        .order_by(Trial.position).limit(1))


def balance_counts(session: Session, study: Study, now: dt.datetime | None = None) -> dict[int, int]:
    """Per pair: regular trials judged plus those handed out whose group's lease still runs.

    An abandoned group stops counting when its lease ends, so its unanswered pairs are drawn
    again; preview runs never count. One statement, so that a choice committed meanwhile (under
    PostgreSQL's read committed, each statement has its own snapshot) moves its trial from live
    to judged without being counted twice or not at all.
    """
    now = now or utcnow()
    counts = {pid: 0 for pid in session.scalars(select(Pair.id).where(Pair.study_id == study.id))}
    counted = session.execute(
        select(Trial.pair_id, func.count(Trial.id))
        .join(Group, Trial.group_id == Group.id)
        .join(Participant, Trial.participant_id == Participant.id)
        .outerjoin(Choice, Choice.trial_id == Trial.id)
        .where(Participant.study_id == study.id, Participant.is_preview.is_(False),
               Trial.is_catch.is_(False),
               or_(Choice.id.is_not(None), Group.lease_expires_at.is_(None),
                   Group.lease_expires_at > now))
        .group_by(Trial.pair_id)).all()
    for pid, n in counted:
        if pid in counts:
            counts[pid] += int(n)
    return counts


def seen_results(session: Session, participant: Participant) -> dict[str, int]:
    """Result -> how many of the participant's trials so far showed it."""
    out: dict[str, int] = {}
    rows = session.execute(select(Trial.is_catch, Trial.catch_shows_b, Pair.asset_a, Pair.asset_b)
                           .join(Pair, Trial.pair_id == Pair.id)
                           .where(Trial.participant_id == participant.id)).all()
    for is_catch, shows_b, a, b in rows:
        for r in ((b if shows_b else a),) if is_catch else (a, b):
            out[r] = out.get(r, 0) + 1
    return out


def _seen_pairs(session: Session, participant: Participant) -> set[int]:
    return set(session.scalars(select(Trial.pair_id).where(
        Trial.participant_id == participant.id, Trial.is_catch.is_(False))).all())


def _pairs_left(session: Session, study: Study, participant: Participant) -> int:
    total = session.scalar(select(func.count()).select_from(Pair).where(Pair.study_id == study.id))
    return int(total or 0) - len(_seen_pairs(session, participant))


def groups_for(session: Session, study: Study) -> int:
    """How many groups a participant actually gets: the study's number, or fewer when the pairs
    run out first (each group takes ``group_size`` pairs the participant has not seen)."""
    total = int(session.scalar(select(func.count()).select_from(Pair)
                               .where(Pair.study_id == study.id)) or 0)
    return max(1, min(study.groups_per_participant, -(-total // study.group_size)))


def draw_next_group(session: Session, study: Study, participant: Participant,
                    rng: random.Random | None = None) -> Group | None:
    """Give the participant their next group (None when they have no group left).

    Serialised per study: the first statement of the transaction is an UPDATE of the study row,
    which holds a row lock on PostgreSQL and the write lock on SQLite until the commit, so the
    balance counts (``balance_counts``: judged plus live) are read by one participant at a time.
    Idempotent: when the latest group still has open trials, that group is returned and nothing
    is drawn. The new group's lease runs ``study.lease_minutes`` from now; each of its trials
    gets three fresh mesh names.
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
        counts = balance_counts(session, study)
        pool = design.draw_pool(session, study)
        drawn = assignment.draw_group(counts, _seen_pairs(session, participant),
                                      study.group_size, rng, catch_pool=sorted(counts),
                                      catch_trials=study.catch_trials, pool=pool,
                                      seen_results=seen_results(session, participant))
        if not drawn:
            session.commit()
            return None
        group = Group(participant_id=participant.id, index=done + 1, size=len(drawn),
                      lease_expires_at=utcnow() + dt.timedelta(minutes=study.lease_minutes))
        session.add(group)
        session.flush()
        for pos, t in enumerate(drawn, 1):
            session.add(Trial(token=new_token(), group_id=group.id, participant_id=participant.id,
                              position=pos, pair_id=t.pair, is_catch=t.is_catch,
                              a_on_left=t.a_on_left, catch_shows_b=t.catch_shows_b,
                              token_original=new_token(),
                              token_left=new_token(), token_right=new_token()))
        regular = [t.pair for t in drawn if not t.is_catch]
        if regular and not participant.is_preview:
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
    """The trial page is being served: its first showing, or again (a reload or a return, so
    the response time will span it)."""
    if trial.first_shown_at is None:
        trial.first_shown_at = utcnow()
        session.commit()
    elif not trial.shown_again:
        trial.shown_again = True
        session.commit()


def trial_view(session: Session, study: Study, trial: Trial) -> dict[str, Any]:
    """What the trial page needs: the trial's own mesh names per viewport and the prompt."""
    pair = session.get(Pair, trial.pair_id)
    if trial.token_original is None:  # a trial drawn before mesh names were per trial
        trial.token_original, trial.token_left, trial.token_right = (
            new_token(), new_token(), new_token())
        session.commit()
    return {"original": trial.token_original, "left": trial.token_left,
            "right": trial.token_right, "prompt": describe_pair(session, pair)}


def describe_pair(session: Session, pair: Pair) -> str:
    """The pair's prompts as a participant reads them, in sentences (both jobs of a pair have
    the same prompts; the stored ``Pair.prompt`` keeps the ``category: prompt`` form for the
    exports)."""
    # In a study over methods a side may be a result made elsewhere, stored with its prompts.
    source = (session.get(Job, pair.job_a_id) if pair.job_a_id is not None
              else session.get(MethodResult, pair.result_a_id))
    return plain_description(source.prompts) if source is not None and source.prompts else pair.prompt


def trial_asset(session: Session, participant: Participant, name: str) -> str | None:
    """The study asset behind one of the participant's per-trial mesh names (None: not theirs)."""
    trial = session.scalar(select(Trial).where(
        Trial.participant_id == participant.id,
        or_(Trial.token_original == name, Trial.token_left == name, Trial.token_right == name)))
    if trial is None:
        return None
    pair = session.get(Pair, trial.pair_id)
    if name == trial.token_original:
        return pair.asset_original
    if trial.is_catch:
        a, b = (pair.asset_b if trial.catch_shows_b else pair.asset_a), pair.asset_original
    else:
        a, b = pair.asset_a, pair.asset_b
    left, right = (a, b) if trial.a_on_left else (b, a)
    return left if name == trial.token_left else right


def shown_ms(trial: Trial) -> int:
    """Milliseconds since the trial was first shown (0 before): a reload keeps counting."""
    if trial.first_shown_at is None:
        return 0
    return max(0, int((utcnow() - trial.first_shown_at).total_seconds() * 1000))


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


def trial_pair(session: Session, trial: Trial) -> Pair:
    return session.get(Pair, trial.pair_id)


def record_no_webgl(session: Session, participant: Participant) -> None:
    """The participant's browser cannot show 3D: remembered (the first time), counted by the
    admin page."""
    if participant.no_webgl_at is None:
        participant.no_webgl_at = utcnow()
        session.commit()
