"""The preference statistics (scipy's binomial test and Wilson interval) give the numbers the
hand-written formulas they replaced gave (``preference_before.json``: 218 cases computed by them)."""
import json
import math
from pathlib import Path

import pytest
from scipy.stats import binomtest

from study_app.stats import preference

BEFORE = json.loads(Path(__file__).with_name("preference_before.json").read_text())


@pytest.mark.parametrize("before", BEFORE, ids=lambda b: f"{b['k']}of{b['n']}")
def test_same_numbers_as_before(before):
    now = preference(before["k"], before["n"]).to_dict()
    assert set(now) == set(before)
    for key, value in before.items():
        if value is None or isinstance(value, int):
            assert now[key] == value, key
        else:
            assert now[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def test_matches_scipy_directly():
    p = preference(150, 190)
    test = binomtest(150, 190, 0.5)
    ci = test.proportion_ci(method="wilson")
    assert (p.ci_low, p.ci_high, p.p_value) == (ci.low, ci.high, test.pvalue)
    assert p.rate == pytest.approx(150 / 190)
    assert p.ci_low < p.rate < p.ci_high
    assert p.p_value < 1e-10


def test_empty_and_invalid():
    empty = preference(0, 0).to_dict()
    assert empty == {"k": 0, "n": 0, "rate_a": None, "ci_low": None, "ci_high": None,
                     "p_value": None}
    assert math.isnan(preference(0, 0).p_value)
    for k, n in [(-1, 3), (4, 3), (0, -1)]:
        with pytest.raises(ValueError):
            preference(k, n)
    with pytest.raises(TypeError):
        preference(1.0, 2)
