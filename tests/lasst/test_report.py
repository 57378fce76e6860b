import json

import pytest

from lasst.report import CategoryReport, KeptView, RunReport
from lasst.settings import StylizeSettings


def _report(**kw):
    cat = CategoryReport(name="floor", id=2, prompt="wooden floor", vertices=300, views_found=100,
                         view_candidates=412, search_attempts=100, ratio_bounds=(0.25, 0.7),
                         iterations=700, preprocess_seconds=1.5, optimize_seconds=30.25,
                         final_losses={"total": -0.3}, clip_score=0.29, clip_score_before=0.21,
                         clip_score_eval=0.29, clip_score_train=0.31,
                         views=(KeptView(0.5, 1.0, 1.2, 0.3),), scored_categories=("floor",))
    fields = dict(categories=(cat,), settings=StylizeSettings(iterations=7, sampling="text2mesh"),
                  model_id="m", seed=0, precision="float32", mlp_precision="float32",
                  device="cpu", vertices=1000, faces=1900, source="room.ply",
                  warnings=("w",), versions={"torch": "2"})
    fields.update(kw)
    return RunReport(**fields)


def test_round_trip_through_json_text(tmp_path):
    report = _report()
    data = report.to_json()
    assert data["categories"][0]["ratio_bounds"] == [0.25, 0.7]
    assert data["settings"]["sampling"] == "text2mesh"
    assert data["categories"][0]["views"] == [
        {"elevation": 0.5, "azimuth": 1.0, "fov": 1.2, "ratio": 0.3}]
    assert RunReport.from_json(json.dumps(data)) == report
    report.write(tmp_path / "report.json")
    assert RunReport.read(tmp_path / "report.json") == report
    assert report.clip_score == pytest.approx(0.29)


def test_unknown_keys_are_ignored_and_missing_ones_named():
    data = _report().to_json()
    data["added_later"] = 1
    data["categories"][0]["also_new"] = {"x": 1}
    assert RunReport.from_json(data) == _report()
    del data["categories"][0]["clip_score"]
    with pytest.raises(ValueError, match=r"report field report.categories\[0\].clip_score is "
                                         r"missing"):
        RunReport.from_json(data)


@pytest.mark.parametrize("change, message", [
    ({"vertices": "many"}, "report field report.vertices must be an integer"),
    ({"settings": {"sampling": "orbit"}}, "sampling must be one of"),
    ({"categories": 3}, "report field report.categories must be a list"),
])
def test_mistyped_fields_are_refused(change, message):
    data = {**_report().to_json(), **change}
    with pytest.raises(ValueError, match=message):
        RunReport.from_json(data)


def test_not_json():
    with pytest.raises(ValueError, match="report is not valid JSON"):
        RunReport.from_json("{")
