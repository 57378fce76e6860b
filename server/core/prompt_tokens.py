"""Prompt lengths in the API process: a prompt CLIP would cut is refused (422) before a job exists.

The configured model's tokenizer (``LASST_CLIP_MODEL``: a local directory, or a hub id in this
machine's Hugging Face cache; never fetched from the network, so a request never waits on the
hub) counts exactly. Where it cannot be loaded (the model is not on the API's machine, as in a
deployment whose workers hold the models), ``lasst.prompts.min_clip_tokens`` counts a lower
bound: what it refuses is too long under any CLIP vocabulary, and what it lets through is counted
again by the worker's tokenizer before the run (the job then fails with the same sentence). The
lower bound is retried for the tokenizer every ``RETRY_S`` seconds: a worker on this machine may
download the model meanwhile.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from lasst.prompts import PromptTooLongError, TokenCounter, check_prompt_tokens, load_token_counter

from server.core.errors import Invalid

RETRY_S = 60.0
_lock = threading.Lock()
_counters: dict[str, tuple[float, TokenCounter]] = {}


def token_counter(model: str) -> TokenCounter:
    """The counter for ``model``, loaded once (the lower bound: again after ``RETRY_S``)."""
    with _lock:
        cached = _counters.get(model)
        if cached is not None and (cached[1].exact or time.monotonic() - cached[0] < RETRY_S):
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
