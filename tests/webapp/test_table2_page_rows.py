"""Table 2 as the experiment page shows it: fixed decimals in every row, and no "all" rows
repeating the one dataset's."""
from __future__ import annotations

from server.webapp.experiments import table2_cells, table2_shown_rows


def _row(dataset, score, sd, secs):
    return {"regularization": "hsv", "sampling": "lasst", "mask": "gt", "dataset": dataset,
            "n_runs": 2, "clip_score_eval_mean": score, "clip_score_eval_sd": sd,
            "optimize_seconds_mean": secs, "variant": "base"}


def test_one_dataset_has_no_all_rows_and_digits_are_fixed():
    rows = [_row("scannet", 0.25, 0.0125, 3.0), _row("all", 0.25, 0.0125, 3.0)]
    shown = table2_shown_rows(rows)
    assert [r["dataset"] for r in shown] == ["scannet"]
    cells = table2_cells(shown[0])
    assert cells[5:8] == ["0.2500", "0.0125", "3.00"], cells
    assert table2_cells(_row("scannet", 0.123456, 0.5, 12.345))[5:8] == ["0.1235", "0.5000",
                                                                          "12.35"]


def test_two_datasets_keep_their_all_rows():
    rows = [_row("scannet", 0.2, 0.01, 3.0), _row("scenenn", 0.3, 0.01, 3.0),
            _row("all", 0.25, 0.05, 3.0)]
    assert table2_shown_rows(rows) == rows


def test_an_unchanged_category_is_flagged_with_its_measured_change():
    from lasst.report import UNCHANGED_BELOW
    from server.webapp.presenters import report_rows

    report = {"categories": [
        {"name": "floor", "color_change": 0.02 / 255, "unchanged": True},
        {"name": "wall", "color_change": 3.0 / 255, "unchanged": False}]}
    rows = report_rows(report)
    assert rows[0]["unchanged"] == ("floor did not change: its colours moved 0.020/255 on "
                                    "average (under 0.05/255)")
    assert rows[1]["unchanged"] is None
    assert UNCHANGED_BELOW == 0.05 / 255
