"""run_to_directory's phases: exporting, then (with a baked texture) baking, announced by a
progress event and a log line before the long step starts."""
from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    from lasst.clip import load_clip
    from lasst.testing import save_tiny_clip

    return load_clip(str(save_tiny_clip(tmp_path_factory.mktemp("clip") / "tiny")), "cpu")


def test_bake_texture_says_so_before_it_starts(tiny_clip, tmp_path):
    from lasst.pipeline import run_to_directory
    from lasst.scene.export import BAKED_FILE
    from lasst.settings import StylizeSettings
    from lasst.testing.synthetic import make_room

    room = make_room(seed=2, target_vertices=1500)
    events: list[tuple[str, str]] = []
    out = tmp_path / "out"

    def log(msg: str) -> None:
        events.append(("log", msg))

    def progress(ev) -> None:
        if ev.starts_phase:
            # nothing of the bake exists when its phase starts
            baked = list(Path(tmp_path).glob(f".out.tmp-*/{BAKED_FILE}"))
            events.append(("phase", ev.phase if not baked else "baked too early"))

    st = StylizeSettings.from_dict({"iterations": 2, "seed": 1, "threads": 1, "image_size": 64,
                                    "max_views": 6, "min_views": 3, "search_candidates": 30,
                                    "score_views": 3})
    run_to_directory(room, {"floor": "wooden floor"}, st, tiny_clip, out, progress=progress,
                     log=log, formats=("glb",), bake_texture=True)
    phases = [x for kind, x in events if kind == "phase"]
    assert phases == ["loading", "searching views", "optimising", "exporting", "baking"]
    at = next(i for i, (k, x) in enumerate(events) if k == "phase" and x == "baking")
    bake_lines = [x for k, x in events[at:] if k == "log" and x.startswith("baking")]
    assert bake_lines and "a few minutes" in bake_lines[0], events[at:]
    assert (out / BAKED_FILE).is_file()
