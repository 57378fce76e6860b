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


# --- participant bootstrap, Bradley-Terry, agreement ----------------------------------------------
def test_participant_bootstrap_is_seeded_and_widens_for_clustered_choices():
    from study_app.stats import participant_bootstrap

    # 10 participants x 20 choices; half always choose A, half never: rate 0.5 either way.
    clustered = [(20, 20)] * 5 + [(0, 20)] * 5
    independent = [(10, 20)] * 10
    a = participant_bootstrap(clustered)
    assert a == participant_bootstrap(clustered)          # seeded: the same interval every time
    uneven = [(k, 20) for k in range(0, 21, 2)]
    assert participant_bootstrap(uneven, seed=1) != participant_bootstrap(uneven, seed=2)
    wilson = preference(100, 200)
    low_c, high_c = a
    low_i, high_i = participant_bootstrap(independent)
    assert high_c - low_c > 2 * (wilson.ci_high - wilson.ci_low)
    assert (low_i, high_i) == (0.5, 0.5)                  # no between-participant spread
    assert all(math.isnan(x) for x in participant_bootstrap([]))


def test_bradley_terry_matches_scipy_maximum_likelihood():
    import numpy as np
    from scipy.optimize import minimize

    from study_app.stats import bradley_terry

    rng = np.random.default_rng(3)
    true = np.array([1.0, 0.0, -0.7])
    wins = []
    for _ in range(600):
        i, j = rng.choice(3, size=2, replace=False)
        p = 1 / (1 + np.exp(true[j] - true[i]))
        wins.append((int(i), int(j)) if rng.random() < p else (int(j), int(i)))
    score = bradley_terry(3, wins, alpha=1e-9)

    def nll(theta):
        return sum(np.logaddexp(0, theta[loser] - theta[winner]) for winner, loser in wins)
    mle = minimize(nll, np.zeros(3), method="BFGS").x
    mle -= mle.mean()
    assert np.allclose(score, mle, atol=1e-3)
    assert np.argsort(score).tolist() == [2, 1, 0]


def test_majority_share():
    from study_app.stats import majority_share

    assert majority_share(7, 10) == 0.7 and majority_share(2, 10) == 0.8
    assert majority_share(5, 10) == 0.5 and math.isnan(majority_share(0, 0))
