"""Statistics for the A/B preference tables: Wilson score interval and exact binomial test.

Plain math (no scipy at run time); ``tests/study_app/test_stats.py`` checks both against
``scipy.stats.binomtest``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Two-sided 95% normal quantile, the value scipy uses for confidence_level=0.95.
Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (no continuity correction) for k successes in n trials.

    Returns ``(nan, nan)`` for ``n == 0``.
    """
    _check_counts(k, n)
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = (z / denom) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = max(0.0, centre - half)
    hi = min(1.0, centre + half)
    # Exact ends at the boundaries (k == 0 or k == n) despite rounding.
    if k == 0:
        lo = 0.0
    if k == n:
        hi = 1.0
    return (lo, hi)


def _log_pmf(i: int, n: int, p: float) -> float:
    if p == 0.0:
        return 0.0 if i == 0 else -math.inf
    if p == 1.0:
        return 0.0 if i == n else -math.inf
    return (math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1)
            + i * math.log(p) + (n - i) * math.log1p(-p))


def binom_test_two_sided(k: int, n: int, p: float = 0.5) -> float:
    """Exact two-sided binomial test p-value of k successes in n trials under H0: rate = p.

    The two-sided p-value sums the probabilities of every outcome no more likely than the one
    observed (the "minlike" rule, as scipy.stats.binomtest), with the same relative tolerance
    of 1e-7 for ties. Returns ``nan`` for ``n == 0``.
    """
    _check_counts(k, n)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be in [0, 1], got {p}")
    if n == 0:
        return math.nan
    ld = _log_pmf(k, n, p)
    if ld == -math.inf:
        return 0.0
    threshold = ld + math.log1p(1e-7)
    # Sum in linear space relative to the largest term to avoid underflow.
    logs = [_log_pmf(i, n, p) for i in range(n + 1)]
    keep = [lv for lv in logs if lv <= threshold]
    if not keep:
        return 0.0
    m = max(keep)
    total = math.exp(m) * math.fsum(math.exp(lv - m) for lv in keep)
    return min(1.0, total)


@dataclass(frozen=True)
class Preference:
    """Rate of choosing A over B with its uncertainty."""

    k: int          # times A was chosen
    n: int          # choices
    rate: float     # k / n (nan when n == 0)
    ci_low: float
    ci_high: float
    p_value: float  # two-sided exact binomial test against 0.5

    def to_dict(self) -> dict:
        def clean(x: float):
            return None if isinstance(x, float) and math.isnan(x) else x
        return {"k": self.k, "n": self.n, "rate_a": clean(self.rate),
                "ci_low": clean(self.ci_low), "ci_high": clean(self.ci_high),
                "p_value": clean(self.p_value)}


def preference(k: int, n: int) -> Preference:
    lo, hi = wilson_interval(k, n)
    return Preference(k=k, n=n, rate=(k / n) if n else math.nan, ci_low=lo, ci_high=hi,
                      p_value=binom_test_two_sided(k, n))


def _check_counts(k: int, n: int) -> None:
    if not (isinstance(k, int) and isinstance(n, int)):
        raise TypeError("k and n must be integers")
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
