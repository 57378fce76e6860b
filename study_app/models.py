"""Tables of the user-study toolbox, on the service's ``server.core.db.Base``.

Created only by the Alembic revisions ``migrations/versions/0002_study_app.py`` and
``0004_study_crowd.py`` (and ``0008_participant_practice.py``, ``0011_study_validity.py``,
``0013_method_studies.py``). Participants
never see a database id: trials and meshes are addressed by random tokens (``Trial.token``,
``Asset.token``), so a URL says nothing about the setting behind it.
"""
from __future__ import annotations

import datetime as dt
import secrets
import uuid
from typing import Any

from sqlalchemy import (JSON, Boolean, CheckConstraint, Float, ForeignKey, Integer, String, Text,
                        UniqueConstraint)
from sqlalchemy import false as sa_false
from sqlalchemy.orm import Mapped, mapped_column, relationship

import server.core.models  # noqa: F401  (scenes and jobs, referenced by foreign keys)
from server.core.db import Base, UTCDateTime, utcnow


def new_id() -> str:
    return str(uuid.uuid4())


def _kept_reference(type_, target: str):
    """A required foreign key whose target may not be deleted while this row exists."""
    return mapped_column(type_, ForeignKey(target, ondelete="RESTRICT"), nullable=False)


def _held_reference(target: str):
    """An optional foreign key whose target may not be deleted while this row points at it."""
    return mapped_column(String(36), ForeignKey(target, ondelete="RESTRICT"), nullable=True)


#: An asset shows exactly one thing: a job's result, a scene's original, or a method's result.
ONE_SOURCE = ("(CASE WHEN job_id IS NULL THEN 0 ELSE 1 END) + (CASE WHEN scene_id IS NULL THEN "
              "0 ELSE 1 END) + (CASE WHEN result_id IS NULL THEN 0 ELSE 1 END) = 1")


def new_token() -> str:
    # Hex only: no letters beyond a-f, so a token can never spell a setting name by chance.
    return secrets.token_hex(16)


class Study(Base):
    __tablename__ = "studies"

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(255), nullable=False)
    # What participants see as the page title (the admin name may say what is compared).
    title: Mapped[str] = mapped_column(String(255), nullable=False)
    consent_text: Mapped[str] = mapped_column(Text, nullable=False)
    group_size: Mapped[int] = mapped_column(Integer, nullable=False, default=30)
    groups_per_participant: Mapped[int] = mapped_column(Integer, nullable=False, default=10)
    catch_trials: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    exclusion_enabled: Mapped[bool] = mapped_column(Boolean, nullable=False, default=True)
    max_catch_failure_rate: Mapped[float] = mapped_column(Float, nullable=False, default=0.25)
    # A fixed completion code (crowdsourcing sites give one per study); None: one per participant.
    completion_code: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # Bumped by every group draw: the UPDATE is the lock that serialises draws of one study.
    draw_seq: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)
    # open: enrolling and running; paused: nothing new handed out; closed: finished for good.
    status: Mapped[str] = mapped_column(String(16), nullable=False, default="open",
                                        server_default="open")
    # A group not finished this long after it was handed out gives its unanswered pairs back.
    lease_minutes: Mapped[int] = mapped_column(Integer, nullable=False, default=60,
                                               server_default="60")
    platform: Mapped[str] = mapped_column(String(16), nullable=False, default="none",
                                          server_default="none")
    completion_url: Mapped[str | None] = mapped_column(Text, nullable=True)
    return_url: Mapped[str | None] = mapped_column(Text, nullable=True)
    # Who participants can write to (shown on the consent page).
    researcher_contact: Mapped[str | None] = mapped_column(Text, nullable=True)
    # A study over methods: {"methods": [names], "reference": name or null}; None: settings.
    methods: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)

    comparisons: Mapped[list["Comparison"]] = relationship(
        back_populates="study", order_by="Comparison.position", cascade="all, delete-orphan")


class Comparison(Base):
    __tablename__ = "study_comparisons"
    __table_args__ = (UniqueConstraint("study_id", "name", name="uq_study_comparisons_study_name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("studies.id", ondelete="CASCADE"), nullable=False, index=True)
    position: Mapped[int] = mapped_column(Integer, nullable=False)
    name: Mapped[str] = mapped_column(String(255), nullable=False)
    setting_a: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    setting_b: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)

    study: Mapped[Study] = relationship(back_populates="comparisons")


class Asset(Base):
    """A mesh a participant's browser may fetch, under an opaque token.

    ``job_id`` set: the job's result OBJ; ``scene_id`` set: the original room; ``result_id``
    set: a result made by another method (``method_results``). Exactly one of the three.
    """

    __tablename__ = "study_assets"
    __table_args__ = (
        UniqueConstraint("study_id", "job_id", name="uq_study_assets_study_job"),
        UniqueConstraint("study_id", "scene_id", name="uq_study_assets_study_scene"),
        UniqueConstraint("study_id", "result_id", name="uq_study_assets_study_result"),
        CheckConstraint(ONE_SOURCE, name="one_source"),
    )

    token: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_token)
    study_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("studies.id", ondelete="CASCADE"), nullable=False, index=True)
    job_id: Mapped[str | None] = mapped_column(
        String(36), ForeignKey("jobs.id", ondelete="RESTRICT"), nullable=True)
    scene_id: Mapped[str | None] = mapped_column(
        String(36), ForeignKey("scenes.id", ondelete="RESTRICT"), nullable=True)
    result_id: Mapped[str | None] = mapped_column(
        String(36), ForeignKey("method_results.id", ondelete="RESTRICT"), nullable=True)


class Pair(Base):
    __tablename__ = "study_pairs"
    __table_args__ = (
        UniqueConstraint("comparison_id", "job_a_id", "job_b_id", name="uq_study_pairs_jobs"),
        UniqueConstraint("comparison_id", "context_key", name="uq_study_pairs_context"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("studies.id", ondelete="CASCADE"), nullable=False, index=True)
    comparison_id: Mapped[int] = mapped_column(
        Integer, ForeignKey("study_comparisons.id", ondelete="CASCADE"), nullable=False, index=True)
    scene_id: Mapped[str] = _kept_reference(String(36), "scenes.id")
    # Each side is a lasst job or, in a study over methods, a result made elsewhere.
    job_a_id: Mapped[str | None] = _held_reference("jobs.id")
    job_b_id: Mapped[str | None] = _held_reference("jobs.id")
    result_a_id: Mapped[str | None] = _held_reference("method_results.id")
    result_b_id: Mapped[str | None] = _held_reference("method_results.id")
    prompt: Mapped[str] = mapped_column(Text, nullable=False)
    asset_original: Mapped[str] = _kept_reference(String(32), "study_assets.token")
    asset_a: Mapped[str] = _kept_reference(String(32), "study_assets.token")
    asset_b: Mapped[str] = _kept_reference(String(32), "study_assets.token")
    # Regular (non-catch) trials handed out so far: the balance counter of the group drawing.
    assigned_count: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    # Hash of (scene, prompts, forbidden prompts, the settings not compared): one pair per context.
    context_key: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)

    comparison: Mapped[Comparison] = relationship()


class Participant(Base):
    __tablename__ = "study_participants"
    __table_args__ = (
        UniqueConstraint("study_id", "code", name="uq_study_participants_code"),
        UniqueConstraint("study_id", "external_id", name="uq_study_participants_external"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    study_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("studies.id", ondelete="CASCADE"), nullable=False, index=True)
    code: Mapped[str] = mapped_column(String(32), nullable=False)
    external_id: Mapped[str | None] = mapped_column(String(255), nullable=True)
    completion_code: Mapped[str] = mapped_column(String(64), nullable=False)
    consented_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    user_agent: Mapped[str | None] = mapped_column(String(512), nullable=True)
    # What a crowd platform's link said besides the participant id (Prolific STUDY_ID/SESSION_ID,
    # MTurk hitId/assignmentId).
    platform_study_id: Mapped[str | None] = mapped_column(String(255), nullable=True)
    platform_session_id: Mapped[str | None] = mapped_column(String(255), nullable=True)
    # An admin's preview run: walks the real pages, never counted anywhere.
    is_preview: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False,
                                             server_default=sa_false())
    # A keyed hash of the client address of the enrolment (rate limit), never the address itself.
    enrol_address: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)
    # When the practice trial of the instructions page was answered (its answer is not kept).
    practice_done_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # The admin's decision, which overrides the catch-trial rule (None: the rule decides).
    excluded_by_admin: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    # When their browser reported that it cannot show 3D (WebGL unavailable).
    no_webgl_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class Group(Base):
    __tablename__ = "study_groups"
    __table_args__ = (UniqueConstraint("participant_id", "index", name="uq_study_groups_index"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    participant_id: Mapped[int] = mapped_column(
        Integer, ForeignKey("study_participants.id", ondelete="CASCADE"), nullable=False, index=True)
    index: Mapped[int] = mapped_column(Integer, nullable=False)  # 1-based
    size: Mapped[int] = mapped_column(Integer, nullable=False)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)
    # After this moment the group's unanswered trials no longer hold their pairs (None: no lease).
    lease_expires_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class Trial(Base):
    __tablename__ = "study_trials"
    __table_args__ = (
        UniqueConstraint("group_id", "position", name="uq_study_trials_position"),
        UniqueConstraint("token", name="uq_study_trials_token"),
        UniqueConstraint("token_original", name="uq_study_trials_token_original"),
        UniqueConstraint("token_left", name="uq_study_trials_token_left"),
        UniqueConstraint("token_right", name="uq_study_trials_token_right"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    token: Mapped[str] = mapped_column(String(32), nullable=False, default=new_token)
    group_id: Mapped[int] = mapped_column(
        Integer, ForeignKey("study_groups.id", ondelete="CASCADE"), nullable=False, index=True)
    participant_id: Mapped[int] = mapped_column(
        Integer, ForeignKey("study_participants.id", ondelete="CASCADE"), nullable=False, index=True)
    position: Mapped[int] = mapped_column(Integer, nullable=False)  # 1-based inside the group
    pair_id: Mapped[int] = mapped_column(
        Integer, ForeignKey("study_pairs.id", ondelete="CASCADE"), nullable=False, index=True)
    # Catch trial: the original room against the pair's A result; "A" is the stylised room.
    is_catch: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False)
    a_on_left: Mapped[bool] = mapped_column(Boolean, nullable=False)
    first_shown_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # The names of this trial's three meshes: fresh per trial, so no name repeats for anyone.
    token_original: Mapped[str | None] = mapped_column(String(32), nullable=True)
    token_left: Mapped[str | None] = mapped_column(String(32), nullable=True)
    token_right: Mapped[str | None] = mapped_column(String(32), nullable=True)
    # A catch trial shows the pair's B result (not its A) against the original.
    catch_shows_b: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False,
                                                server_default=sa_false())
    # The trial page was served again (a reload or a return): its response time spans that.
    shown_again: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False,
                                              server_default=sa_false())


class Choice(Base):
    __tablename__ = "study_choices"
    __table_args__ = (
        UniqueConstraint("trial_id", name="uq_study_choices_trial"),
        CheckConstraint("side IN ('left', 'right')", name="side"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    trial_id: Mapped[int] = mapped_column(
        Integer, ForeignKey("study_trials.id", ondelete="CASCADE"), nullable=False)
    participant_id: Mapped[int] = mapped_column(
        Integer, ForeignKey("study_participants.id", ondelete="CASCADE"), nullable=False, index=True)
    side: Mapped[str] = mapped_column(String(8), nullable=False)
    chose_a: Mapped[bool] = mapped_column(Boolean, nullable=False)
    response_ms: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)
