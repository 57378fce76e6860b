"""What the pages compute without a server: progress and ETA, the form's settings."""
from __future__ import annotations

import datetime as dt
from types import SimpleNamespace

import pytest

from server.webapp import presenters

NOW = dt.datetime(2026, 1, 1, 12, 0, 0, tzinfo=dt.timezone.utc)


def _job(**kw):
    base = dict(id="j1", status="running", prompts={"floor": "a", "wall": "b"}, settings={"iterations": 100},
                category_count=2, iterations=100, category_index=2, category_name="wall",
                iteration=50, loss=-0.25, started_at=NOW - dt.timedelta(seconds=30), timings=None,
                error=None, cancel_requested=False)
    base.update(kw)
    return SimpleNamespace(**base)


def test_progress_counts_categories_and_measures_the_rate():
    p = presenters.progress(_job(), now=NOW)
    assert (p["done"], p["total"], p["percent"]) == (150, 200, 75.0)
    assert p["rate_per_s"] == pytest.approx(5.0)       # 150 iterations in 30 s
    assert p["eta_s"] == pytest.approx(10.0)           # 50 to go at 5 per second
    assert "category 2 of 2 (wall)" in p["caption"] and "iteration 50 of 100" in p["caption"]
    assert "loss -0.2500" in p["caption"] and "about 10 s left" in p["caption"]
    assert p["can_cancel"] and not p["terminal"]


def test_progress_of_other_states():
    queued = presenters.progress(_job(status="queued", category_index=None, iteration=None,
                                      started_at=None), now=NOW)
    assert queued["percent"] == 0 and queued["eta_s"] is None and queued["can_cancel"]
    done = presenters.progress(_job(status="succeeded", timings={"total_s": 75.2}), now=NOW)
    assert done["percent"] == 100 and done["terminal"] and not done["can_cancel"]
    assert "2 categories × 100 iterations in 1 min 15 s" == done["caption"]
    failed = presenters.progress(_job(status="failed", error="out of memory"), now=NOW)
    assert failed["caption"] == "out of memory" and failed["status_text"] == "Failed"
    asked = presenters.progress(_job(cancel_requested=True), now=NOW)
    assert not asked["can_cancel"] and "cancelling" in asked["caption"]


def test_form_choices_come_from_lasst_settings():
    from lasst.settings import MASK_CHOICES, REGULARIZATION_CHOICES, SAMPLING_CHOICES, StylizeSettings

    got = {c.name: (c.choices, c.default) for c in presenters.method_choices()}
    d = StylizeSettings()
    assert got == {"sampling": (SAMPLING_CHOICES, d.sampling), "mask": (MASK_CHOICES, d.mask),
                   "regularization": (REGULARIZATION_CHOICES, d.regularization)}


def test_other_settings_lines():
    assert presenters.parse_options("image_size = 64\n# note\n\nlook_at = category\nlr=1e-3") == {
        "image_size": 64, "look_at": "category", "lr": 0.001}
    with pytest.raises(ValueError, match="line 1: expected 'name = value'"):
        presenters.parse_options("image_size 64")


def test_category_colours_are_distinct():
    colours = {presenters.category_color(i) for i in range(41)}
    assert len(colours) == 41
