"""The trial page's configuration is declared once (static/shared/trial_config.json): the server
builds only declared fields, and static/trial.js reads no field the declaration lacks."""
from __future__ import annotations

import re

import pytest

from study_app.trial_config import SHAPE_FILE, shape, trial_config

ROOT = SHAPE_FILE.parents[2]
BASE = {"trial": "t", "shownMs": 0, "choiceUrl": "/c", "nextUrl": "/n", "noWebglUrl": "/w"}


def test_trial_js_reads_only_declared_fields():
    used = set(re.findall(r"\bcfg\.(\w+)", (ROOT / "static" / "trial.js").read_text()))
    assert used, "trial.js reads no cfg field"
    assert used <= set(shape()["fields"]), used - set(shape()["fields"])
    assert set(shape()["required"]) <= set(shape()["fields"])


def test_the_server_builds_declared_shapes_only():
    light = trial_config(**BASE, room="/r.glb", colors={"left": "/a", "right": "/b"})
    assert light["room"] == "/r.glb"
    assert trial_config(**BASE, meshes={"original": "/o", "left": "/a", "right": "/b"})
    for bad, says in [({**BASE, "room": "/r", "colors": {}, "setting": "x"}, "not declared"),
                      ({"trial": "t", "room": "/r", "colors": {}}, "lacks"),
                      ({**BASE}, "either room and colors or meshes"),
                      ({**BASE, "room": "/r", "colors": {}, "meshes": {}}, "either")]:
        with pytest.raises(ValueError, match=says):
            trial_config(**bad)
