"""SQLAlchemy 2 models of the job service. Tables are created only by Alembic (``migrations/``).

File paths are stored relative to ``LASST_DATA_DIR`` (see ``server.core.storage``).
"""
from __future__ import annotations

import datetime as dt
import uuid
from typing import Any, Literal, get_args

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship

from server.core.db import Base, UTCDateTime, utcnow

#: Where a scan comes from; results are reported per dataset (the paper's Table 1 columns).
Dataset = Literal["scannet", "scenenn", "other"]
DATASETS: tuple[str, ...] = get_args(Dataset)
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]
JOB_STATUSES: tuple[str, ...] = get_args(JobStatus)
TERMINAL_STATUSES = ("succeeded", "failed", "cancelled")


def _one_of(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


def new_id() -> str:
    return str(uuid.uuid4())


class Scene(Base):
    __tablename__ = "scenes"
    __table_args__ = (
        CheckConstraint(_one_of("dataset", DATASETS), name="dataset"),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    dataset: Mapped[str] = mapped_column(String(16), nullable=False, index=True)
    name: Mapped[str] = mapped_column(String(255), nullable=False, default="")
    mesh_path: Mapped[str] = mapped_column(String(1024), nullable=False)
    labels_path: Mapped[str | None] = mapped_column(String(1024), nullable=True)
    predicted_labels_path: Mapped[str | None] = mapped_column(String(1024), nullable=True)
    num_vertices: Mapped[int] = mapped_column(Integer, nullable=False)
    num_faces: Mapped[int] = mapped_column(Integer, nullable=False)
    has_colors: Mapped[bool] = mapped_column(Boolean, nullable=False, default=True)
    # [{"id": 2, "name": "floor", "vertices": 1234}, ...] from the ground-truth labels.
    categories: Mapped[list[dict[str, Any]]] = mapped_column(JSON, nullable=False, default=list)
    # Same shape, from the predicted labels (None when the scene has none).
    predicted_categories: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    warnings: Mapped[list[str]] = mapped_column(JSON, nullable=False, default=list)
    # How the labels were predicted (``labels=auto``): the sidecar ``lasst.labeling`` writes
    # beside the label file (format ``lasst-predicted-labels/1``); None for uploaded labels.
    labels_provenance: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # sha256 of the uploaded files and what they mean (``server.scenes.content``): the same
    # upload again is this scene. None for scenes stored before the hash was kept.
    content_hash: Mapped[str | None] = mapped_column(String(64), nullable=True, unique=True,
                                                     index=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)

    jobs: Mapped[list["Job"]] = relationship(back_populates="scene", passive_deletes=True)


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(_one_of("status", JOB_STATUSES), name="status"),
        Index("ix_jobs_status_created_at", "status", "created_at"),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    scene_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("scenes.id", ondelete="RESTRICT"), nullable=False, index=True
    )
    # {category as given: prompt}; categories resolved to NYU40 names.
    prompts: Mapped[dict[str, str]] = mapped_column(JSON, nullable=False)
    forbidden: Mapped[list[str]] = mapped_column(JSON, nullable=False, default=list)
    # The full StylizeSettings.to_dict() the job runs with (study app pairs jobs by it).
    settings: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    clip_model: Mapped[str] = mapped_column(String(1024), nullable=False, default="")

    status: Mapped[str] = mapped_column(String(16), nullable=False, default="queued", index=True)
    # Progress: category i of k, iteration, current loss.
    category_index: Mapped[int | None] = mapped_column(Integer, nullable=True)
    category_count: Mapped[int | None] = mapped_column(Integer, nullable=True)
    category_name: Mapped[str | None] = mapped_column(String(64), nullable=True)
    iteration: Mapped[int | None] = mapped_column(Integer, nullable=True)
    iterations: Mapped[int | None] = mapped_column(Integer, nullable=True)
    loss: Mapped[float | None] = mapped_column(Float, nullable=True)
    # What the run is doing: one of lasst.pipeline.PHASES (null before the worker starts it).
    phase: Mapped[str | None] = mapped_column(String(32), nullable=True)

    timings: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    clip_score: Mapped[float | None] = mapped_column(Float, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result_dir: Mapped[str | None] = mapped_column(String(1024), nullable=True)

    idempotency_key: Mapped[str | None] = mapped_column(String(255), nullable=True, unique=True)
    request_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False)
    attempts: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    worker: Mapped[str | None] = mapped_column(String(255), nullable=True)

    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)
    enqueued_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    started_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    heartbeat_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)

    scene: Mapped[Scene] = relationship(back_populates="jobs")


class JobLosses(Base):
    """A job's loss curve (per category: iterations and each term, thinned to a few hundred
    points) and the clock its time estimate reads, written by its worker with the progress.

    Its own row, not columns of ``jobs``: lists and polls of jobs never read the curve, and the
    page that draws it reads one row by key.
    """

    __tablename__ = "job_losses"

    job_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    attempt: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    # {"categories": [{"name", "iterations", "semantic", "forbidden", "regularization", "total"}]}
    history: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    # {"phase_started_at": iso, "optimise_s", "iterations_timed", "search_s": [...]}
    clock: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)


# --- experiments: a matrix of runs x variants x seeds expanded into jobs -----------------------
class Experiment(Base):
    """One request of ``POST /experiments``: its validated body (``spec``, the shape of
    ``lasst.experiments.ExperimentSpec.to_dict``) and what the expansion left out (``skipped``).
    Its jobs are the ``experiment_jobs`` rows; its status is derived from theirs."""

    __tablename__ = "experiments"

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    name: Mapped[str] = mapped_column(String(255), nullable=False)
    spec: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    skipped: Mapped[list[dict[str, Any]]] = mapped_column(JSON, nullable=False, default=list)
    clip_model: Mapped[str] = mapped_column(String(1024), nullable=False, default="")
    idempotency_key: Mapped[str | None] = mapped_column(String(255), nullable=True, unique=True)
    request_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False)
    # The study made from this experiment (``POST /experiments/{id}/study``). No foreign key:
    # the study's tables belong to the study domain, a layer above these models.
    study_id: Mapped[str | None] = mapped_column(String(36), nullable=True, unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)

    jobs: Mapped[list["ExperimentJob"]] = relationship(
        back_populates="experiment", cascade="all, delete-orphan", passive_deletes=True)


class ExperimentJob(Base):
    """A job as one cell of an experiment: run (index into the spec's runs), variant, seed.

    ``reused``: the job existed (succeeded, same scene, prompts, settings and CLIP model) before
    the experiment asked for it. One job may be a cell of several experiments."""

    __tablename__ = "experiment_jobs"
    __table_args__ = (
        UniqueConstraint("experiment_id", "run", "variant", "seed", name="uq_experiment_jobs_cell"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    experiment_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("experiments.id", ondelete="CASCADE"), nullable=False, index=True)
    job_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("jobs.id", ondelete="RESTRICT"), nullable=False, index=True)
    run: Mapped[int] = mapped_column(Integer, nullable=False)
    variant: Mapped[str] = mapped_column(String(255), nullable=False)
    variant_index: Mapped[int] = mapped_column(Integer, nullable=False)
    seed: Mapped[int] = mapped_column(Integer, nullable=False)
    # lasst.experiments.content_key of the cell: scene, prompts and every setting.
    content_key: Mapped[str] = mapped_column(String(64), nullable=False, index=True)
    reused: Mapped[bool] = mapped_column(Boolean, nullable=False, default=False)

    experiment: Mapped[Experiment] = relationship(back_populates="jobs")
    job: Mapped[Job] = relationship()


#: What a worker process knows about its CLIP model.
ModelStatus = Literal["loading", "loaded", "failed"]
MODEL_STATUSES: tuple[str, ...] = get_args(ModelStatus)


class WorkerProcess(Base):
    """A worker process that runs jobs, and the CLIP model it loaded (or why it could not).

    Written only by that process (``server.jobs.workers.report_worker``) at start and every few seconds;
    a row whose heartbeat is older than ``heartbeat_stale_s`` is a worker that stopped.
    """

    __tablename__ = "workers"
    __table_args__ = (CheckConstraint(_one_of("model_status", MODEL_STATUSES), name="model_status"),)

    name: Mapped[str] = mapped_column(String(255), primary_key=True)
    clip_model: Mapped[str] = mapped_column(String(1024), nullable=False)
    model_status: Mapped[str] = mapped_column(String(16), nullable=False)
    model_error: Mapped[str | None] = mapped_column(Text, nullable=True)
    started_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)
    heartbeat_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow,
                                                      index=True)


class Throttle(Base):
    """Failed attempts of one kind by one client (``server.core.throttle``): ``key`` is
    ``<kind>:<client address>``; ``failures`` counts those since ``window_start``. In the
    database so that every API process of a deployment (and the embedded one) shares it."""

    __tablename__ = "throttles"

    key: Mapped[str] = mapped_column(String(255), primary_key=True)
    failures: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    window_start: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, index=True)


class RevokedSession(Base):
    """A web-app session signed out: its cookie is refused until it would have expired anyway
    (``expires_at``), after which the row may go."""

    __tablename__ = "revoked_sessions"

    session_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, index=True)


class MethodResult(Base):
    """A result of a scene made by other code (a method other than lasst, run elsewhere): its
    uploaded files under ``method_results/<id>/`` and, beside them, the mesh as the study shows
    it (``canonical``: vertices in the scene's frame, faces, colours or UVs and one texture).

    ``prompts`` is ``{NYU40 name: text}`` like a job's, so that a result and a job of one scene
    and prompts are one context. ``content_hash`` (the files, the scene, the method and the
    prompts) makes an upload sent twice the one row. ``distance`` is the measured 95th
    percentile surface distance to the scene and ``tolerance`` the bound it passed
    (``lasst.scene.sameroom``), in scene units."""

    __tablename__ = "method_results"
    __table_args__ = (Index("ix_method_results_scene_method", "scene_id", "method"),)

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    scene_id: Mapped[str] = mapped_column(
        String(36), ForeignKey("scenes.id", ondelete="RESTRICT"), nullable=False, index=True)
    method: Mapped[str] = mapped_column(String(64), nullable=False, index=True)
    prompts: Mapped[dict[str, str]] = mapped_column(JSON, nullable=False)
    notes: Mapped[str] = mapped_column(Text, nullable=False, default="")
    # The uploaded mesh's storage key and the names of the files stored beside it.
    mesh_path: Mapped[str] = mapped_column(String(1024), nullable=False)
    files: Mapped[list[str]] = mapped_column(JSON, nullable=False, default=list)
    canonical_path: Mapped[str] = mapped_column(String(1024), nullable=False)
    # "vertex" (vertex colours) or "texture" (a base-colour texture over UVs).
    colour_kind: Mapped[str] = mapped_column(String(16), nullable=False)
    num_vertices: Mapped[int] = mapped_column(Integer, nullable=False)
    num_faces: Mapped[int] = mapped_column(Integer, nullable=False)
    distance: Mapped[float] = mapped_column(Float, nullable=False)
    tolerance: Mapped[float] = mapped_column(Float, nullable=False)
    warnings: Mapped[list[str]] = mapped_column(JSON, nullable=False, default=list)
    content_hash: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)


# --- share links: a read-only view of a job or an experiment for someone not signed in ----------
SHARE_KINDS = ("job", "experiment")


class Share(Base):
    """A share link. Only the SHA-256 of its token is kept: a leaked table opens nothing, and the
    link is shown once, when it is made. Its job or experiment going takes the link with it."""

    __tablename__ = "shares"
    __table_args__ = (
        CheckConstraint(_one_of("kind", SHARE_KINDS), name="kind"),
        CheckConstraint("(job_id IS NULL) <> (experiment_id IS NULL)", name="one_target"),
    )

    id: Mapped[str] = mapped_column(String(36), primary_key=True, default=new_id)
    kind: Mapped[str] = mapped_column(String(16), nullable=False)
    job_id: Mapped[str | None] = mapped_column(
        String(36), ForeignKey("jobs.id", ondelete="CASCADE"), nullable=True, index=True)
    experiment_id: Mapped[str | None] = mapped_column(
        String(36), ForeignKey("experiments.id", ondelete="CASCADE"), nullable=True, index=True)
    token_hash: Mapped[str] = mapped_column(String(64), nullable=False, unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime(), nullable=False)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime(), nullable=True)
