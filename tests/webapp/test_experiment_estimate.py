"""The run-time estimate's rate choice (``server.experiments.estimate.rate_for``): measured rates
kept apart by mask mode, the nearest room sizes deciding, the documented default otherwise."""
from __future__ import annotations

import pytest

from server.experiments.estimate import (DEFAULT_RATE_VERTICES, DEFAULT_SECONDS_PER_ITERATION,
                                         NEAREST, Rate, mode_of, rate_for)


def test_mask_modes_have_their_own_rates():
    assert mode_of("none") == "none"
    assert mode_of("gt") == mode_of("predicted") == "masked"
    rates = [Rate("masked", 90_000, 0.4), Rate("none", 90_000, 2.0)]
    assert rate_for(rates, "none", 89_000) == (2.0, "measured")
    assert rate_for(rates, "masked", 89_000) == (0.4, "measured")


def test_the_nearest_room_sizes_decide_and_one_outlier_does_not():
    small = [Rate("masked", 1_000, s) for s in (0.10, 0.11, 0.12, 0.13, 5.0)]  # one slow run
    large = [Rate("masked", 90_000, s) for s in (0.9, 1.0, 1.1)]
    assert len(small) == NEAREST
    rate, source = rate_for(small + large, "masked", 1_200)
    assert source == "measured" and rate == pytest.approx(0.12)
    rate, _ = rate_for(small + large, "masked", 80_000)
    assert 0.9 <= rate <= 1.1


def test_without_a_finished_job_of_the_mode_the_default_grows_with_the_room():
    rates = [Rate("masked", 90_000, 0.4)]
    fixed, per = DEFAULT_SECONDS_PER_ITERATION["none"]
    rate, source = rate_for(rates, "none", DEFAULT_RATE_VERTICES)
    assert source == "default" and rate == pytest.approx(fixed + per)
    assert rate_for([], "none", 2 * DEFAULT_RATE_VERTICES)[0] > rate
    assert rate_for([], "none", 10_000)[0] > rate_for([], "masked", 10_000)[0]
