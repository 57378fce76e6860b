import math
import random

import pytest
from scipy.stats import binomtest

from study_app.stats import binom_test_two_sided, preference, wilson_interval


CASES = [(0, 1), (1, 1), (0, 10), (10, 10), (5, 10), (3, 10), (7, 9), (15, 19), (30, 30),
         (150, 190), (76, 100), (60, 99), (1, 300), (299, 300), (2312, 3000), (6000, 12000),
         (6100, 12000)]


@pytest.mark.parametrize("k,n", CASES)
def test_binomial_matches_scipy(k, n):
    assert binom_test_two_sided(k, n) == pytest.approx(binomtest(k, n, 0.5).pvalue,
                                                       rel=1e-9, abs=1e-300)


@pytest.mark.parametrize("k,n", CASES)
def test_wilson_matches_scipy(k, n):
    ci = binomtest(k, n, 0.5).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(ci.low, abs=1e-12)
    assert hi == pytest.approx(ci.high, abs=1e-12)


def test_random_cases_and_other_null():
    rng = random.Random(4)
    for _ in range(200):
        n = rng.randint(1, 400)
        k = rng.randint(0, n)
        p = rng.choice([0.5, 0.3, 0.71, 0.05])
        assert binom_test_two_sided(k, n, p) == pytest.approx(binomtest(k, n, p).pvalue,
                                                              rel=1e-8, abs=1e-300)
        ci = binomtest(k, n).proportion_ci(method="wilson")
        lo, hi = wilson_interval(k, n)
        assert (lo, hi) == (pytest.approx(ci.low, abs=1e-12), pytest.approx(ci.high, abs=1e-12))


def test_empty_and_invalid():
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    assert math.isnan(binom_test_two_sided(0, 0))
    assert preference(0, 0).to_dict()["rate_a"] is None
    for k, n in [(-1, 3), (4, 3), (0, -1)]:
        with pytest.raises(ValueError):
            wilson_interval(k, n)
    with pytest.raises(ValueError):
        binom_test_two_sided(1, 2, 1.5)


def test_preference_fields():
    p = preference(150, 190)
    assert p.rate == pytest.approx(150 / 190)
    assert p.ci_low < p.rate < p.ci_high
    assert p.p_value < 1e-10
