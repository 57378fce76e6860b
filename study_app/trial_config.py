"""The trial page's configuration (``#trial-config``), in the shape declared once in
``static/shared/trial_config.json``, which ``static/trial.js`` reads too."""
from __future__ import annotations

import json
from functools import lru_cache
from typing import Any

from server.core.threejs import STATIC_DIR

SHAPE_FILE = STATIC_DIR / "shared" / "trial_config.json"


@lru_cache(maxsize=1)
def shape() -> dict[str, Any]:
    return json.loads(SHAPE_FILE.read_text())


def trial_config(**fields: Any) -> dict[str, Any]:
    """The configuration of one trial page; a field the shape does not declare, a missing
    required one, or both or neither of a light room (``room`` + ``colors``) and whole meshes
    (``meshes``) is a ``ValueError``."""
    declared, required = shape()["fields"], shape()["required"]
    unknown = sorted(set(fields) - set(declared))
    if unknown:
        raise ValueError(f"trial config fields not declared in {SHAPE_FILE.name}: {unknown}")
    missing = [k for k in required if k not in fields]
    if missing:
        raise ValueError(f"trial config lacks the required fields {missing}")
    light = "room" in fields and "colors" in fields
    if light == ("meshes" in fields):
        raise ValueError("a trial config has either room and colors or meshes")
    return fields
