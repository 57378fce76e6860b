"""The job page's captions per phase and its time left, from a job row and its worker's clock:
the time left cannot rise during a view search; the CLIP change keeps its sign and digits."""
from __future__ import annotations

import datetime as dt
from types import SimpleNamespace

import pytest

from server.webapp import presenters

T0 = dt.datetime(2026, 1, 1, 12, 0, 0, tzinfo=dt.timezone.utc)


def _job(**kw):
    base = dict(id="j1", status="running", prompts={"floor": "a", "wall": "b", "sofa": "c"},
                settings={"iterations": 100, "sampling": "lasst"}, category_count=3,
                iterations=100, category_index=2, category_name="wall", iteration=0, loss=None,
                started_at=T0, timings=None, error=None, cancel_requested=False,
                phase="searching views")
    base.update(kw)
    return SimpleNamespace(**base)


def _clock(**kw):
    base = {"phase": "searching views", "category_index": 2, "phase_started_at": T0.isoformat(),
            "optimise_s": 50.0, "iterations_timed": 100, "search_s": [10.0], "phases": []}
    base.update(kw)
    return base


def test_captions_of_every_phase():
    cap = lambda **kw: presenters.progress(_job(**kw), now=T0, clock=_clock())["caption"]
    assert cap(phase="loading", category_index=1).startswith("loading the scene and the model")
    assert cap().startswith("searching views for wall (2 of 3)")
    assert cap(phase="optimising", iteration=120, iterations=700, loss=-0.5).startswith(
        "optimising wall (2 of 3): iteration 120 of 700 · loss -0.5000")
    assert cap(phase="exporting").startswith("exporting")
    assert cap(phase="baking").startswith("baking the texture")
    one = presenters.progress(_job(prompts={"floor": "a"}, category_count=1, category_index=1,
                                   category_name="floor", phase="optimising", iteration=3),
                              now=T0, clock=_clock())
    assert one["caption"].startswith("optimising floor: iteration 3 of 100")


def test_time_left_during_a_search_only_falls():
    job, clock = _job(), _clock()
    # rate 2 it/s; 200 iterations to go (categories 2 and 3) = 100 s; one search to come after
    # this one (10 s, the mean of those done) and this one's 10 s less what it ran
    etas = [presenters.progress(job, now=T0 + dt.timedelta(seconds=s), clock=clock)["eta_s"]
            for s in (0, 1, 2.5, 6, 9.9, 10, 15, 60)]
    assert etas[0] == pytest.approx(120.0)
    assert etas == sorted(etas, reverse=True)
    assert etas[-1] == pytest.approx(110.0)  # a long search holds it, never raises it


def test_no_rate_no_number_and_none_while_writing():
    first = presenters.progress(_job(category_index=1, category_name="floor"), now=T0,
                                clock=_clock(optimise_s=0.0, iterations_timed=0, search_s=[]))
    assert first["eta_s"] is None and "estimating the time left" in first["caption"]
    writing = presenters.progress(_job(phase="exporting", category_index=3, iteration=100),
                                  now=T0, clock=_clock())
    assert writing["eta_s"] is None


def test_timeline_names_and_times_each_phase():
    clock = _clock(phases=[["loading", 1, "", 1.2], ["searching views", 1, "floor", 3.0],
                           ["optimising", 1, "floor", 61.0], ["searching views", 2, "wall", None]])
    t = presenters.progress(_job(), now=T0, clock=clock)["timeline"]
    assert [x["caption"] for x in t] == ["loading the scene and the model",
                                         "searching views for floor (1 of 3)",
                                         "optimising floor (1 of 3)",
                                         "searching views for wall (2 of 3)"]
    assert [x["duration"] for x in t] == ["1.2 s", "3.0 s", "1 min 01 s", ""]


@pytest.mark.parametrize(("before", "after", "shown"), [
    (-0.11494, -0.11491, "+0.000030"), (0.2, 0.2123, "+0.0123"), (0.3, 0.25, "-0.0500"),
    (0.1, 0.1, "+0.0000"), (None, 0.1, "–")])
def test_clip_change(before, after, shown):
    assert presenters.signed_change(before, after) == shown
