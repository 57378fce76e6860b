"""A scan without labels has a way on without `lasst label`: `mask=none` styles the whole room
as one prompt (the ablation's single run), so the categories it names need not be in the
scene; per category the same prompt is refused, naming what the scene has."""

import json

import numpy as np
import pytest

from lasst.cli import main
from lasst.prompts import PromptError, resolve_prompts
from lasst.scene import load_scene
from lasst.testing.synthetic_scans import make_scan_room, write_scan_ply


def test_whole_room_prompts_need_no_categories():
    specs = resolve_prompts({"floor": "wooden floor", "wall": "red brick"}, {}, whole_room=True)
    assert [(s.category.name, s.text) for s in specs] == [("floor", "wooden floor"),
                                                         ("wall", "red brick")]
    with pytest.raises(PromptError, match="'floor' .* is not in this scene; present: none"):
        resolve_prompts({"floor": "wooden floor"}, {})
    # every other check still holds for a whole-room run
    with pytest.raises(PromptError, match="maps to no NYU40|not a|unknown"):
        resolve_prompts({"spaceship": "chrome"}, {}, whole_room=True)
    with pytest.raises(PromptError, match="is empty"):
        resolve_prompts({"floor": "  "}, {}, whole_room=True)


def test_stylize_an_unlabelled_scan_with_mask_none(tmp_path, tiny_clip_dir, capsys):
    room = make_scan_room(seed=3, noise=0.008, warp=0.08, doorway=True)
    mesh = write_scan_ply(room, tmp_path / "scan.ply", up="+z", textured=False)
    fast = ["--clip", str(tiny_clip_dir), "--iterations", "2", "--image-size", "64",
            "--max-views", "6", "--min-views", "3", "--search-candidates", "30",
            "--score-views", "3"]
    out = tmp_path / "out"
    assert main(["stylize", str(mesh), "--prompt", "floor=wooden floor", "-o", str(out),
                 *fast]) == 2
    assert "not in this scene" in capsys.readouterr().err
    assert not out.exists()
    assert main(["stylize", str(mesh), "--prompt", "floor=wooden floor", "--mask", "none",
                 "-o", str(out), *fast]) == 0
    report = json.loads((out / "report.json").read_text())
    assert [c["name"] for c in report["categories"]] == ["room"]
    assert report["settings"]["mask"] == "none"
    assert (out / "scene.obj").is_file()
    assert load_scene(mesh).labels.max() == 0 and len(room.vertices) > 0
    assert np.isfinite(report["categories"][0]["iterations"])
