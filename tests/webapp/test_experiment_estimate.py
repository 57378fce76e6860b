"""The service's one run-time estimator (``server.jobs.estimate``): a job's fixed cost, its view
searches and its iterations measured apart, kept apart by mask mode and device, the nearest room
sizes deciding, the documented default otherwise, a basis for every estimate; and the queue."""
from __future__ import annotations

import pytest

from server.jobs.estimate import (DEFAULT_VERTICES, DEFAULTS, NEAREST, Measured, estimate_run,
                                  measure, mode_of)


def _m(mode, vertices, per_it, fixed=10.0, search=2.0, device="auto"):
    return Measured(mode, device, vertices, fixed, search, per_it)


def test_mask_modes_and_devices_have_their_own_rates():
    assert mode_of("none") == "none"
    assert mode_of("gt") == mode_of("predicted") == "masked"
    runs = [_m("masked", 90_000, 0.4), _m("none", 90_000, 2.0),
            _m("masked", 90_000, 0.01, device="cuda")]
    whole = estimate_run(runs, "none", "auto", 89_000, 100, 1, searches=False)
    assert whole.iteration_s == 2.0 and whole.source == "measured"
    masked = estimate_run(runs, "gt", "auto", 89_000, 100, 2)
    assert masked.iteration_s == 0.4
    # fixed once, a search per category, every iteration of every category
    assert masked.seconds == pytest.approx(10.0 + 2 * 2.0 + 200 * 0.4)
    assert estimate_run(runs, "gt", "cuda", 89_000, 100, 2).iteration_s == 0.01


def test_fixed_costs_dominate_a_short_job():
    # 2:03 to 3:10 for 2 x 20 iterations: most of it loading, searching and exporting
    runs = [measure({"mask": "gt", "device": "auto"}, 20, 2, 12_000, 130.0,
                    {"iterations_timed": 40, "optimise_s": 20.0, "search_s": [30.0, 40.0]})]
    m = runs[0]
    assert (m.fixed_s, m.search_s, m.iteration_s) == (pytest.approx(40.0), 35.0, 0.5)
    est = estimate_run(runs, "gt", "auto", 12_000, 20, 2)
    assert est.seconds == pytest.approx(130.0)
    # a longer job of the same kind: its iterations grow, its fixed part does not
    assert estimate_run(runs, "gt", "auto", 12_000, 200, 2).seconds == pytest.approx(
        40.0 + 70.0 + 400 * 0.5)
    assert "per job" in est.basis and "view search" in est.basis and "1 job measured" in est.basis


def test_the_nearest_room_sizes_decide_and_one_outlier_does_not():
    small = [_m("masked", 1_000, s) for s in (0.10, 0.11, 0.12, 0.13, 5.0)]  # one slow run
    large = [_m("masked", 90_000, s) for s in (0.9, 1.0, 1.1)]
    assert len(small) == NEAREST
    est = estimate_run(small + large, "gt", "auto", 1_200, 10, 1)
    assert est.source == "measured" and est.iteration_s == pytest.approx(0.12)
    assert 0.9 <= estimate_run(small + large, "gt", "auto", 80_000, 10, 1).iteration_s <= 1.1


def test_without_a_finished_job_of_the_mode_the_default_grows_with_the_room():
    runs = [_m("masked", 90_000, 0.4)]
    fixed, _, at_zero, per = DEFAULTS["none"]
    est = estimate_run(runs, "none", "auto", DEFAULT_VERTICES, 10, 1, searches=False)
    assert est.source == "default" and est.iteration_s == pytest.approx(at_zero + per)
    assert est.seconds == pytest.approx(fixed + 10 * (at_zero + per))
    assert "default" in est.basis
    assert estimate_run([], "none", "auto", 2 * DEFAULT_VERTICES, 10, 1).seconds > est.seconds
    assert (estimate_run([], "none", "auto", 10_000, 10, 1).iteration_s
            > estimate_run([], "gt", "auto", 10_000, 10, 1).iteration_s)
