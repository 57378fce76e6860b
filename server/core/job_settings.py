"""The settings a job runs with: lasst's ``StylizeSettings``, less what the server chooses.

The API's choices and defaults come from ``lasst.settings`` (one place): a field a request leaves
out means lasst's default, and the stored job records every value it runs with.
"""
from __future__ import annotations

import dataclasses
import json
from typing import Any, Literal

from lasst.settings import (MASK_CHOICES, REGULARIZATION_CHOICES, SAMPLING_CHOICES,
                            StylizeSettings)

from server.core.errors import Invalid

#: Execution knobs the server picks per machine: a job may not set them, and they never make
#: two jobs differ.
SERVER_OWNED_SETTINGS = frozenset({"device", "threads", "precision", "mlp_precision"})

#: lasst's default of every setting.
DEFAULTS: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(StylizeSettings)}

Sampling = Literal[SAMPLING_CHOICES]  # type: ignore[valid-type]
Mask = Literal[MASK_CHOICES]  # type: ignore[valid-type]
Regularization = Literal[REGULARIZATION_CHOICES]  # type: ignore[valid-type]


def full_settings(values: dict[str, Any]) -> dict[str, Any]:
    """Every setting of a run (lasst's defaults filled in), JSON-able; bad values are ``Invalid``."""
    try:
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
