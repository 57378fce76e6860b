"""The library's commands' environment: every ``LASST_*`` variable ``lasst`` reads, read here
(the service reads its own through ``server.core.settings``; the library has no web
dependency). A command line flag wins over its variable; the variable over the default."""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass

DEFAULT_CLIP_MODEL = "openai/clip-vit-base-patch32"
DEFAULT_SEGMENTER_MODEL = "CIDAS/clipseg-rd64-refined"


@dataclass(frozen=True)
class LibraryEnv:
    """The variables as set (None when unset or empty)."""

    clip_model: str | None = None              # LASST_CLIP_MODEL
    segmenter_model: str | None = None         # LASST_SEGMENTER_MODEL
    api_token: str | None = None               # LASST_API_TOKEN
    server: str | None = None                  # LASST_SERVER: `lasst submit`'s service
    max_experiment_jobs_text: str | None = None  # LASST_MAX_EXPERIMENT_JOBS

    @property
    def max_experiment_jobs(self) -> int | None:
        """``LASST_MAX_EXPERIMENT_JOBS`` as a number (ValueError, one sentence, when it is not)."""
        raw = self.max_experiment_jobs_text
        if raw is None:
            return None
        try:
            return int(raw)
        except ValueError:
            raise ValueError(f"LASST_MAX_EXPERIMENT_JOBS must be an integer; got {raw!r}") from None


def read_env(environ: Mapping[str, str] | None = None) -> LibraryEnv:
    """The library's variables from ``environ`` (default: this process's environment)."""
    env = os.environ if environ is None else environ

    def get(name: str) -> str | None:
        return env.get(name) or None

    return LibraryEnv(clip_model=get("LASST_CLIP_MODEL"),
                      segmenter_model=get("LASST_SEGMENTER_MODEL"),
                      api_token=get("LASST_API_TOKEN"),
                      server=get("LASST_SERVER"),
                      max_experiment_jobs_text=env.get("LASST_MAX_EXPERIMENT_JOBS"))
