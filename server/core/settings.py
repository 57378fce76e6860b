"""Service configuration: one pydantic-settings model read from ``LASST_*`` environment variables.

The embedded default (``lasst serve``) needs no variable at all: the database and the broker are
SQLite files inside the data directory. A deployment sets ``LASST_DATABASE_URL`` (PostgreSQL) and
``LASST_BROKER_URL`` (Redis) and points every server and worker at the same storage: a shared
``LASST_DATA_DIR`` or an object store (``LASST_STORAGE_URL``).
"""
from __future__ import annotations

import os
import secrets
from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from lasst.env import DEFAULT_CLIP_MODEL

from server.core.storage import Storage
from server.core.storage_open import check_storage_url, open_storage


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="LASST_", extra="ignore")

    node_modules: Path | None = Field(
        default=None,
        description="Where three.js and the API docs' scripts are installed (npm ci). Default: "
                    "the repository's node_modules.",
    )
    data_dir: Path = Field(
        default=Path(".lasst-data"),
        description="Scenes, results and (embedded mode) the SQLite files live here.",
    )
    storage_url: str | None = Field(
        default=None,
        description="Where scenes, results and study caches live: unset = the data directory; "
                    "s3://bucket/prefix = an S3-compatible store (endpoint and credentials from "
                    "the AWS_* variables).",
    )
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL. Default: sqlite:///<data_dir>/lasst.sqlite3",
    )
    broker_url: str | None = Field(
        default=None,
        description="Celery broker URL. Default: sqla+sqlite:///<data_dir>/broker.sqlite3",
    )
    api_token: str | None = Field(
        default=None,
        description="Bearer token. Default: read from <data_dir>/api_token, generated on first use.",
    )
    clip_model: str = Field(
        default=DEFAULT_CLIP_MODEL,
        description="CLIP model used by every job: a hub id or a local directory (server's choice).",
    )
    segmenter_model: str | None = Field(
        default=None,
        description="CLIPSeg model (a local directory saved with save_pretrained, or a hub id "
                    "already in the local cache) that finds object categories in an unlabelled "
                    "scan, as `lasst label --find` does; unset = none.",
    )
    device: str = Field(default="auto", description="torch device for workers: auto, cpu, cuda, cuda:N")
    threads: int = Field(default=0, ge=0, description="torch CPU threads per job; 0 = all physical cores")
    max_upload_mb: float = Field(default=200, gt=0, description="Cap on one upload request, in MiB.")
    max_iterations: int = Field(default=5000, ge=1, description="Largest `iterations` a job may ask for.")
    max_body_mb: float = Field(
        default=4, gt=0, description="Cap on a JSON or form request body, in MiB (counted while "
        "it is read; uploads have LASST_MAX_UPLOAD_MB)."
    )
    max_texture_mpx: float = Field(
        default=17, gt=0, description="Most texels (millions) the textures of one uploaded scene "
        "may hold, read from their headers before anything is decoded (17 admits a 4096² "
        "phone-scan atlas)."
    )
    max_scene_vertices: int = Field(
        default=4_000_000, ge=1, description="Most vertices an uploaded scene may have once "
        "every mesh instance of a glTF is placed."
    )
    max_side_file_mb: float = Field(
        default=64, gt=0, description="Cap on each file an uploaded mesh names (an OBJ's "
        "material library and textures), in MiB."
    )
    max_scene_faces: int = Field(
        default=8_000_000, ge=1, description="Most faces an uploaded scene may have once every "
        "mesh instance of a glTF is placed (an index accessor's count / 3, counted from headers)."
    )
    max_decoded_mb: float = Field(
        default=1536, gt=0, description="Most MiB the arrays of an uploaded scene may decode to, "
        "counted before decoding (lasst.scene.budgets): 8 bytes per number of every glTF "
        "accessor and of an OBJ's lines, 48 bytes per vertex and face of each placed instance."
    )
    upload_memory_mb: float = Field(
        default=4096, gt=0, description="Address space of the child process that reads an "
        "uploaded scene (RLIMIT_AS), in MiB: the API itself never decodes an upload."
    )
    upload_read_s: float = Field(
        default=300, gt=0, description="Seconds the child process that reads an uploaded scene "
        "(and predicts its labels for labels=auto) may take before it is stopped."
    )
    db_pool_size: int = Field(default=5, ge=1, description="Database connections kept open "
                              "per API or worker process (PostgreSQL).")
    db_max_overflow: int = Field(default=5, ge=0, description="Connections opened beyond the "
                                 "pool under load (PostgreSQL).")
    db_pool_timeout_s: float = Field(
        default=5, gt=0, description="How long a request waits for a free database connection "
        "before it is answered 503 with Retry-After."
    )
    max_experiment_jobs: int = Field(
        default=500, ge=1, description="Most jobs one experiment may expand to (POST /experiments)."
    )

    # Worker behaviour.
    job_time_limit_s: int = Field(
        default=4 * 3600, ge=10, description="Hard time limit of one job (seconds)."
    )
    job_soft_time_limit_s: int | None = Field(
        default=None, description="Soft limit; default: hard limit minus 60 s (at least 90% of it)."
    )
    visibility_timeout_s: int | None = Field(
        default=None,
        description="Redis visibility timeout; must exceed the hard limit. Default: hard limit + 30 min.",
    )
    progress_interval_s: float = Field(
        default=0.5, gt=0, description="Least time between two progress writes to the jobs table."
    )
    heartbeat_stale_s: float = Field(
        default=30.0,
        gt=0,
        description="A running job whose heartbeat is older than this is considered orphaned.",
    )
    reaper_interval_s: float = Field(
        default=15.0, gt=0, description="How often a worker looks for orphaned jobs."
    )
    recover_on_startup: bool = Field(
        default=True, description="On server start, re-send queued jobs and requeue orphaned ones."
    )
    queued_resend_s: float = Field(
        default=120, gt=0, description="A queued job waiting this long while the broker holds "
        "fewer messages than there are queued jobs is sent again by the workers' periodic "
        "recovery (a broker restarted without its messages); a duplicate is dropped at claim."
    )
    max_attempts: int = Field(
        default=3, ge=1, description="A job whose worker died this many times is marked failed."
    )

    # Study participants: enrolments (consents) allowed per window, per client address and per study.
    study_enrol_per_address: int = Field(
        default=20, ge=1, description="Enrolments one client address may make in one study per window."
    )
    study_enrol_per_study: int = Field(
        default=1000, ge=1, description="Enrolments one study accepts per window, from all addresses."
    )
    study_enrol_window_s: int = Field(
        default=3600, ge=1, description="The window of the study enrolment limits, in seconds."
    )
    # Guessing: failed sign-ins and participant codes allowed per client address and window.
    signin_failures: int = Field(
        default=10, ge=1, description="Wrong API tokens one client address may type on the "
        "sign-in form per window; more answer 429 (a right token too) until the window ends.")
    code_failures: int = Field(
        default=10, ge=1, description="Unknown participant codes one client address may type "
        "per window; more answer 429 until the window ends.")
    share_failures: int = Field(
        default=20, ge=1, description="Unknown, revoked or expired share links one client "
        "address may open per window; more answer 429 (a live link too) until the window ends.")
    throttle_window_s: int = Field(
        default=60, ge=1, description="The window of the sign-in, participant-code and share-link limits, "
        "in seconds; it starts at a client's first failure.")
    result_ttl_days: float | None = Field(
        default=None, gt=0,
        description="When set, each worker's periodic sweep (every reaper interval) deletes "
        "finished jobs, rows and result files, this many days after they finished; jobs a "
        "study uses are kept.",
    )
    max_job_memory_mb: float | None = Field(
        default=None, gt=0,
        description="Largest worst-case peak memory (MiB) a job may need, checked before it is "
        "queued and again by the worker. Default: what this host can give one worker (its "
        "memory, or its cgroup's limit, less 1 GiB for the process itself).",
    )

    @field_validator("data_dir")
    @classmethod
    def _expand(cls, value: Path) -> Path:
        return Path(os.path.expanduser(str(value))).resolve()

    @field_validator("storage_url")
    @classmethod
    def _check_storage_url(cls, value: str | None) -> str | None:
        return check_storage_url(value)

    @model_validator(mode="after")
    def _check_limits(self) -> "Settings":
        if self.job_soft_time_limit_s is not None and self.job_soft_time_limit_s >= self.job_time_limit_s:
            raise ValueError("LASST_JOB_SOFT_TIME_LIMIT_S must be below LASST_JOB_TIME_LIMIT_S")
        if self.visibility_timeout_s is not None and self.visibility_timeout_s <= self.job_time_limit_s:
            raise ValueError(
                "LASST_VISIBILITY_TIMEOUT_S must exceed LASST_JOB_TIME_LIMIT_S, otherwise Redis "
                "redelivers jobs that are still running"
            )
        return self

    # Derived values -------------------------------------------------------------------------
    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{self.data_dir / 'lasst.sqlite3'}"

    @property
    def resolved_broker_url(self) -> str:
        if self.broker_url:
            return self.broker_url
        return f"sqla+sqlite:///{self.data_dir / 'broker.sqlite3'}"

    @property
    def soft_time_limit_s(self) -> int:
        if self.job_soft_time_limit_s is not None:
            return self.job_soft_time_limit_s
        return max(int(self.job_time_limit_s * 0.9), self.job_time_limit_s - 60)

    @property
    def resolved_visibility_timeout_s(self) -> int:
        if self.visibility_timeout_s is not None:
            return self.visibility_timeout_s
        return self.job_time_limit_s + 1800

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    @property
    def max_body_bytes(self) -> int:
        return int(self.max_body_mb * 1024 * 1024)

    @property
    def scene_budget(self):
        """What an uploaded scene may decode to (``lasst.scene.budgets.LoadBudget``)."""
        from lasst.scene.budgets import LoadBudget

        return LoadBudget(max_texels=int(self.max_texture_mpx * 1_000_000),
                          max_vertices=self.max_scene_vertices,
                          max_side_file_bytes=int(self.max_side_file_mb * 2**20),
                          max_faces=self.max_scene_faces,
                          max_decoded_bytes=int(self.max_decoded_mb * 2**20),
                          texels_setting="LASST_MAX_TEXTURE_MPX",
                          vertices_setting="LASST_MAX_SCENE_VERTICES",
                          side_file_setting="LASST_MAX_SIDE_FILE_MB",
                          faces_setting="LASST_MAX_SCENE_FACES",
                          decoded_setting="LASST_MAX_DECODED_MB")

    @property
    def storage(self) -> Storage:
        """One object per process and configuration (an object-store client is reused)."""
        return open_storage(self.data_dir, self.storage_url)

    def resolve_api_token(self, create: bool = True) -> str:
        """The bearer token: LASST_API_TOKEN, else the one saved in the data dir (made on first use)."""
        if self.api_token:
            return self.api_token
        path = self.storage.token_file
        if path.exists():
            token = path.read_text().strip()
            if token:
                return token
        if not create:
            raise RuntimeError(f"no API token: set LASST_API_TOKEN or create {path}")
        self.data_dir.mkdir(parents=True, exist_ok=True)
        token = secrets.token_urlsafe(32)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(token + "\n")
        try:
            # Another process may have won the race: keep the first token written.
            os.link(tmp, path)
        except FileExistsError:
            token = path.read_text().strip()
        finally:
            tmp.unlink(missing_ok=True)
        return token


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()


def reset_settings_cache() -> None:
    get_settings.cache_clear()
