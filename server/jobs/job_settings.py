"""The settings a job runs with: lasst's ``StylizeSettings``, less what the server chooses, and
the length of its prompts.

The API's choices and defaults come from ``lasst.settings`` (one place): a field a request leaves
out means lasst's default, and the stored job records every value it runs with.

Prompt lengths in the API process: a prompt CLIP would cut is refused (422) before a job exists.
The configured model's tokenizer (``LASST_CLIP_MODEL``: a local directory, or a hub id in this
machine's Hugging Face cache; never fetched from the network, so a request never waits on the
hub) counts exactly. Where it cannot be loaded (the model is not on the API's machine, as in a
deployment whose workers hold the models), ``lasst.prompts.min_clip_tokens`` counts a lower
bound: what it refuses is too long under any CLIP vocabulary, and what it lets through is counted
again by the worker's tokenizer before the run (the job then fails with the same sentence). The
lower bound is retried for the tokenizer every ``TOKENIZER_RETRY_S`` seconds: a worker on this
machine may download the model meanwhile.
"""
from __future__ import annotations

import dataclasses
import json
import threading
import time
import typing
from collections.abc import Mapping, Sequence
from typing import Any, Literal

from lasst.prompts import PromptTooLongError, TokenCounter, check_prompt_tokens, load_token_counter
from lasst.settings import (MASK_CHOICES, REGULARIZATION_CHOICES, RUN_SETTINGS,
                            SAMPLING_CHOICES, StylizeSettings)

from server.core.errors import Invalid

#: The run settings a job may choose: exact either way, they change only how fast it runs.
JOB_RUN_SETTINGS = frozenset({"render_ahead", "search_batch"})
#: The other run settings (device, threads, precision, ...) are the server's, per machine: a job
#: may not set them, and they never make two jobs differ.
SERVER_OWNED_SETTINGS = frozenset(RUN_SETTINGS) - JOB_RUN_SETTINGS

_HINTS = typing.get_type_hints(StylizeSettings)
_TYPE_WORDS = {"bool": "boolean (true or false)", "int": "number", "float": "number",
               "str": "string"}

#: lasst's default of every setting.
DEFAULTS: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(StylizeSettings)}

Sampling = Literal[SAMPLING_CHOICES]  # type: ignore[valid-type]
Mask = Literal[MASK_CHOICES]  # type: ignore[valid-type]
Regularization = Literal[REGULARIZATION_CHOICES]  # type: ignore[valid-type]


def _json_type_ok(hint: Any, value: Any) -> bool:
    """Whether a JSON value has the setting's own type: a boolean for a bool, a number (not a
    boolean, not a string) for an int or a float, a string for a str, a list of those for a
    tuple. lasst's ``coerce_setting`` would turn "5" into 5 and true into 1: fine for a command
    line, not for an API whose clients must send what they mean."""
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            return False
        items = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        return len(items) == len(value) and all(_json_type_ok(h, v) for h, v in zip(items, value))
    if hint is bool:
        return isinstance(value, bool)
    if hint in (int, float):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    return True


def check_setting_types(values: dict[str, Any], where: str = "options") -> None:
    """ValueError (one sentence) for the first setting whose JSON value is not of its type."""
    for name, value in values.items():
        hint = _HINTS.get(name)
        if hint is not None and not _json_type_ok(hint, value):
            kind = getattr(hint, "__name__", None) or str(hint).replace("typing.", "")
            raise ValueError(f"{where}: {name} must be a JSON {_TYPE_WORDS.get(kind, kind)}, "
                             f"got {type(value).__name__} {str(value)[:40]!r}")


def full_settings(values: dict[str, Any]) -> dict[str, Any]:
    """Every setting of a run (lasst's defaults filled in), JSON-able; bad values are ``Invalid``."""
    try:
        check_setting_types(values, "settings")
        return StylizeSettings.from_dict(dict(values)).to_dict()
    except (ValueError, TypeError) as exc:
        raise Invalid(str(exc)) from None


def canonical(value: Any) -> str:
    """One string per JSON value (sorted keys), to compare settings and prompt sets."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def comparable_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """A stored job's settings with every default filled in and the server's knobs removed."""
    try:
        full = full_settings(settings or {})
    except Invalid:
        full = dict(settings or {})
    return {k: json.loads(canonical(v)) for k, v in full.items() if k not in SERVER_OWNED_SETTINGS}


def host_memory_mb() -> float:
    """What this host can give one worker: its memory or its cgroup's limit, less 1 GiB for the
    process itself (Python, torch, the model's code), at least 512 MiB."""
    import os

    sizes = []
    try:
        sizes.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError):
        pass
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = open(path).read().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:
            sizes.append(int(text))
    if not sizes:
        return 4096.0
    return max(512.0, min(sizes) / 2**20 - 1024)


def check_job_memory(job_settings: dict[str, Any], n_vertices: int, n_faces: int,
                     limit_mb: float | None) -> None:
    """``Invalid`` when the job's worst-case peak memory exceeds ``limit_mb`` (default: the
    host's, ``host_memory_mb``)."""
    from lasst.memory import estimate_peak_memory

    limit = limit_mb if limit_mb is not None else host_memory_mb()
    estimate = estimate_peak_memory(n_vertices, n_faces, job_settings)
    if estimate.total > limit * 2**20:
        raise Invalid(
            f"this job would need up to {estimate.describe()} on this scene of {n_vertices} "
            f"vertices, more than the {limit:,.0f} MiB a job may use here "
            "(LASST_MAX_JOB_MEMORY_MB); lower n_views, n_augs, image_size, view_pool or the "
            "MLP's size")


TOKENIZER_RETRY_S = 60.0
_counters_lock = threading.Lock()
_counters: dict[str, tuple[float, TokenCounter]] = {}


def token_counter(model: str) -> TokenCounter:
    """The counter for ``model``, loaded once (the lower bound: again after
    ``TOKENIZER_RETRY_S``)."""
    with _counters_lock:
        cached = _counters.get(model)
        if cached is not None and (cached[1].exact
                                   or time.monotonic() - cached[0] < TOKENIZER_RETRY_S):
            return cached[1]
        counter = load_token_counter(model)
        _counters[model] = (time.monotonic(), counter)
        return counter


def check_prompts_fit(prompts: Sequence[tuple[str, str]], job_settings: Mapping[str, Any] | Any,
                      model: str, where: str = "") -> None:
    """Raise `Invalid` (422) when a text of the run (prompts in the template, joined for
    ``mask=none``, forbidden prompts) is over CLIP's token limit; ``where`` prefixes the sentence
    (e.g. which run of an experiment)."""
    try:
        check_prompt_tokens(list(prompts), job_settings, token_counter(model))
    except PromptTooLongError as exc:
        raise Invalid(f"{where}{exc}") from None
