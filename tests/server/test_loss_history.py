"""The curve a worker keeps (``server.jobs.progress.LossHistory``): every iteration up to the limit,
then evenly thinned from iteration 1 with the latest iteration always last; and its clock
(``RunClock``): optimising seconds and iterations, each view search's seconds."""
from __future__ import annotations

import time

import pytest

from server.jobs.progress import LossHistory, RunClock


def _terms(i: int) -> dict:
    return {"semantic": -i / 1000, "forbidden": 0.1, "regularization": i / 1e4,
            "total": -i / 1000 + 0.1 + i / 1e4}


def test_short_runs_keep_every_iteration():
    h = LossHistory(max_points=500)
    h.start(0, "floor")
    for i in range(1, 301):
        h.add(0, "floor", i, _terms(i))
    [cat] = h.snapshot()["categories"]
    assert cat["name"] == "floor" and cat["iterations"] == list(range(1, 301))
    assert cat["semantic"][9] == pytest.approx(-0.01)


def test_long_runs_are_thinned_evenly_with_the_latest_last():
    h = LossHistory(max_points=500)
    for i in range(1, 2001):
        h.add(1, "wall", i, _terms(i))
        snap = h.snapshot()["categories"]
        its = snap[1]["iterations"]
        assert len(its) <= 501, (i, len(its))
        assert its[-1] == i and its[0] == 1
    its = h.snapshot()["categories"][1]["iterations"]
    steps = {b - a for a, b in zip(its[:-1], its[1:-1])}
    assert steps == {4}, steps  # 2000 iterations: every 4th kept (500 points), evenly spaced
    assert len(its) == 500 + 1 and its[-1] == 2000
    # a category not started yet shows as an empty, unnamed entry before it
    assert h.snapshot()["categories"][0]["iterations"] == []
    # non-finite values come back as null
    h.add(1, "wall", 2001, {"semantic": float("nan"), "total": float("inf")})
    last = h.snapshot()["categories"][1]
    assert last["semantic"][-1] is None and last["total"][-1] is None


def test_bad_limit():
    with pytest.raises(ValueError, match="at least 2"):
        LossHistory(max_points=1)


def test_the_clock_times_searches_apart_from_optimising():
    c = RunClock()
    c.enter("loading", 1)
    c.enter("searching views", 1)
    time.sleep(0.2)
    c.enter("optimising", 1)
    for _ in range(3):
        time.sleep(0.02)
        c.iteration(1)
    c.enter("searching views", 2)
    time.sleep(0.1)
    snap = c.snapshot()
    assert snap["phase"] == "searching views" and snap["category_index"] == 2
    assert len(snap["search_s"]) == 1 and snap["search_s"][0] >= 0.2
    assert snap["iterations_timed"] == 3
    assert 0.05 <= snap["optimise_s"] < 0.2  # the search before and after is not in it
    # the optimising seconds do not grow while a search runs
    time.sleep(0.05)
    assert c.snapshot()["optimise_s"] == snap["optimise_s"]
