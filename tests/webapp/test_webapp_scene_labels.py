"""What the scene page says about predicted labels, without a server: the segmenter's readiness
(checked from its files, no weights loaded), the confidence legend and the masks offered."""
from __future__ import annotations

import datetime as dt
import json

import pytest

from server.core.schemas import SceneStored
from server.scenes.service import SEGMENTER_SETTING, segmenter_problem
from server.webapp import presenters
from server.webapp.scenes import _method_choices


@pytest.fixture(scope="module")
def tiny_clipseg(tmp_path_factory):
    from lasst.testing import save_tiny_clipseg

    return save_tiny_clipseg(tmp_path_factory.mktemp("clipseg"))


def test_no_segmenter_says_which_setting_to_set():
    problem = segmenter_problem(None)
    assert f"set {SEGMENTER_SETTING} to a CLIPSeg model" in problem
    assert SEGMENTER_SETTING == "LASST_SEGMENTER_MODEL"


def test_a_saved_clipseg_is_ready(tiny_clipseg):
    assert segmenter_problem(str(tiny_clipseg)) is None


def test_what_is_not_a_loadable_clipseg_is_named(tiny_clipseg, tmp_path):
    assert "names no model here" in segmenter_problem(str(tmp_path / "nowhere"))
    assert "names no model here" in segmenter_problem("nobody/no-such-model-here")
    clip = tmp_path / "clip"
    clip.mkdir()
    (clip / "config.json").write_text(json.dumps({"model_type": "clip"}))
    (clip / "model.safetensors").write_bytes(b"x")
    assert "is not a CLIPSeg model (its config.json says 'clip')" in segmenter_problem(str(clip))
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "config.json").write_text((tiny_clipseg / "config.json").read_text())
    assert "no weight files" in segmenter_problem(str(bare))


def test_confidence_summary_counts_vertices_below_the_threshold():
    labels = [2, 2, 2, 2, 1, 1, 0, 22]
    conf = [1.0, 0.9, 0.4, 0.5, 0.2, 0.8, 0.3, 1.0]
    s = presenters.confidence_summary(labels, conf)
    assert s["threshold"] == presenters.LOW_CONFIDENCE == 0.5
    assert s["below"] == pytest.approx(3 / 8)            # 0.4, 0.2, 0.3; 0.5 itself is not below
    by_name = {c["name"]: c for c in s["classes"]}
    assert by_name["floor"]["below"] == pytest.approx(1 / 4) and by_name["floor"]["vertices"] == 4
    assert by_name["wall"]["below"] == pytest.approx(1 / 2)
    assert by_name["unlabelled"]["below"] == 1.0 and by_name["ceiling"]["below"] == 0.0
    assert [c["name"] for c in s["classes"]][0] == "floor"   # the largest class first
    assert presenters.confidence_summary(labels, None) is None
    assert [presenters.percent(x) for x in (0, 0.0004, 0.123)] == ["0 %", "< 0.1 %", "12.3 %"]


def _scene(categories, predicted=None) -> SceneStored:
    return SceneStored(id="s1", dataset="other", name="s", mesh_path="m", labels_path=None,
                       predicted_labels_path=None, num_vertices=10, num_faces=5,
                       has_colors=True, categories=categories, predicted_categories=predicted,
                       warnings=[], created_at=dt.datetime(2026, 1, 1))


def test_the_job_form_offers_only_the_masks_the_scene_can_run():
    def masks(scene):
        (mask,) = [c for c in _method_choices(scene) if c.name == "mask"]
        return mask.choices, mask.default

    floor = [{"id": 2, "name": "floor", "vertices": 5}]
    assert masks(_scene(floor)) == (("gt", "none"), "gt")
    assert masks(_scene(floor, predicted=floor)) == (("gt", "predicted", "none"), "gt")
    assert masks(_scene([])) == (("none",), "none")
