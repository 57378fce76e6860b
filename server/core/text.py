"""The one check of every string a client sends: text, not too long, quoted short.

JSON can carry a lone surrogate (``"\\ud800"``) and a URL a NUL (``%00``): Python holds both as
``str``, but neither can be encoded as UTF-8 nor stored by PostgreSQL, so such a value must be
refused before it reaches a row, a log line or an answer. Refusals quote only a short prefix
(``preview``), so a megabyte of input is never echoed.
"""
from __future__ import annotations

import re
from typing import Annotated, Any

from fastapi import Path, Query
from pydantic import AfterValidator

#: How much of a refused value an error message shows.
PREVIEW_CHARS = 40

#: Length caps by kind of string (characters).
MAX_ID = 64
MAX_NAME = 255
MAX_PROMPT = 1000
MAX_KEY = 64
MAX_IDEMPOTENCY_KEY = 255

_BAD_CHARS = re.compile("[\x00\ud800-\udfff]")


def preview(value: Any, limit: int = PREVIEW_CHARS) -> str:
    """``repr`` of at most ``limit`` characters of ``value`` (surrogates escaped), marked when cut."""
    text = value if isinstance(value, str) else str(value)
    cut = len(text) > limit
    shown = text[:limit].encode("utf-8", "backslashreplace").decode("utf-8")
    return repr(shown) + ("..." if cut else "")


def text_problem(value: Any, what: str, max_len: int) -> str | None:
    """Why ``value`` is not acceptable text for ``what`` (one sentence), or None."""
    if not isinstance(value, str):
        return f"{what} must be a string; got {type(value).__name__}"
    bad = _BAD_CHARS.search(value)
    if bad is not None:
        kind = "a NUL character" if bad.group() == "\x00" else "a lone surrogate (not UTF-8 text)"
        return f"{what} contains {kind} at position {bad.start()}: {preview(value)}"
    if len(value) > max_len:
        return f"{what} is longer than {max_len} characters: {preview(value)}"
    return None


def check_text(value: Any, what: str, max_len: int) -> str:
    """``value`` when it is acceptable text, else ``ValueError`` with one sentence."""
    problem = text_problem(value, what, max_len)
    if problem is not None:
        raise ValueError(problem)
    return value


def check_strings_in(value: Any, what: str, max_len: int = MAX_PROMPT, depth: int = 0) -> None:
    """Every string (keys and values) inside a JSON value, e.g. a job's ``options``."""
    if depth > 8:
        raise ValueError(f"{what} is nested too deeply")
    if isinstance(value, str):
        check_text(value, what, max_len)
    elif isinstance(value, dict):
        for key, item in value.items():
            check_text(key, f"a key of {what}", MAX_KEY)
            check_strings_in(item, f"{what}.{key}", max_len, depth + 1)
    elif isinstance(value, (list, tuple)):
        for item in value:
            check_strings_in(item, what, max_len, depth + 1)


#: What an id (of a job, scene, experiment, study) is made of: it names files and storage keys,
#: so it is checked as an id before any file operation, never taken as a path or a pattern.
_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


def check_id(value: Any, what: str) -> str:
    """``value`` when it is an id (letters, digits, ``-`` and ``_``, at most ``MAX_ID``), else
    ``ValueError`` with one sentence."""
    check_text(value, what, MAX_ID)
    if not _ID.fullmatch(value):
        raise ValueError(f"{what} must be letters, digits, '-' and '_' (an id such as "
                         f"'3f2c…'), got {preview(value)}")
    return value


def check_prompts(value: dict[str, str]) -> dict[str, str]:
    """``{category: prompt}`` as the API takes it (``POST /jobs`` and every run of an
    experiment): text category names and prompts within their caps, no style images; stripped.
    Every other prompt rule is ``lasst.prompts``'."""
    out: dict[str, str] = {}
    for key, prompt in value.items():
        check_text(key, "a category name of prompts", MAX_KEY)
        where = f"the prompt for {preview(key.strip(), 20)}"
        text = check_text(prompt, where, 10 * MAX_PROMPT).strip()
        if len(text) > MAX_PROMPT:
            raise ValueError(f"{where} is longer than {MAX_PROMPT} characters")
        if text.lower().startswith("image:"):
            raise ValueError("style-image prompts are not accepted over the API; use text")
        out[key.strip()] = text
    return out


def _id_checker(what: str):
    def check(value: str) -> str:
        return check_id(value, what)
    return check


#: ``_ID`` as the OpenAPI document declares it, so that a client knows an id's shape.
ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]*$"


def _id_path(what: str):
    # The pattern is declared for clients; ``check_id`` enforces it with its own sentence.
    return Annotated[str, Path(max_length=MAX_ID, json_schema_extra={"pattern": ID_PATTERN},
                               description=f"{what}: letters, digits, '-' and '_'"),
                     AfterValidator(_id_checker(what))]


#: A path id (``/jobs/{job_id}``): checked text of at most ``MAX_ID`` characters, else 422.
JobIdPath = _id_path("the job id")
SceneIdPath = _id_path("the scene id")
ExperimentIdPath = _id_path("the experiment id")
StudyIdPath = _id_path("the study id")
ResultIdPath = _id_path("the result id")
ShareIdPath = _id_path("the share id")
#: An id given as a query filter.
SceneIdQuery = Annotated[str | None, Query(max_length=MAX_ID, json_schema_extra={"pattern": ID_PATTERN}),
                         AfterValidator(lambda v: v if v is None else _id_checker("scene_id")(v))]
