"""Statistics of the A/B preference tables: scipy's exact binomial test and its Wilson interval."""
from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.stats import binomtest


@dataclass(frozen=True)
class Preference:
    """Rate of choosing A over B with its uncertainty."""

    k: int          # times A was chosen
    n: int          # choices
    rate: float     # k / n (nan when n == 0)
    ci_low: float   # Wilson score 95% interval (no continuity correction)
    ci_high: float
    p_value: float  # two-sided exact binomial test against 0.5

    def to_dict(self) -> dict:
        def clean(x: float):
            return None if isinstance(x, float) and math.isnan(x) else x
        return {"k": self.k, "n": self.n, "rate_a": clean(self.rate),
                "ci_low": clean(self.ci_low), "ci_high": clean(self.ci_high),
                "p_value": clean(self.p_value)}


def preference(k: int, n: int) -> Preference:
    """A chosen ``k`` times in ``n`` choices; every statistic is nan when ``n == 0``."""
    if not (isinstance(k, int) and isinstance(n, int)):
        raise TypeError(f"k and n must be integers, got {k!r} and {n!r}")
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return Preference(k=0, n=0, rate=math.nan, ci_low=math.nan, ci_high=math.nan,
                          p_value=math.nan)
    test = binomtest(k, n, 0.5)
    ci = test.proportion_ci(confidence_level=0.95, method="wilson")
    return Preference(k=k, n=n, rate=k / n, ci_low=float(ci.low), ci_high=float(ci.high),
                      p_value=float(test.pvalue))
