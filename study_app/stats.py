"""Statistics of the A/B preference tables: scipy's exact binomial test and its Wilson interval;
a participant-level bootstrap interval; Bradley-Terry scores (``choix``); majority agreement."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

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


# --- clustering by participant, Bradley-Terry, agreement ------------------------------------------
BOOTSTRAP_SEED = 20251214  # fixed: the same choices always give the same intervals
BOOTSTRAP_RESAMPLES = 2000


def participant_bootstrap(per_participant: Sequence[tuple[int, int]],
                          resamples: int = BOOTSTRAP_RESAMPLES,
                          seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """95% percentile interval of the rate of A when participants, not choices, are resampled.

    ``per_participant``: (times A chosen, choices) of each participant who judged the cell. Each
    resample draws as many participants as there are, with replacement, and takes the pooled
    rate sum(k) / sum(n); a participant's choices stay together, so the interval widens when
    participants disagree with each other more than independent choices would. ``(nan, nan)``
    when there is no choice.
    """
    arr = np.asarray([(k, n) for k, n in per_participant if n > 0], dtype=np.int64).reshape(-1, 2)
    if len(arr) == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(arr), size=(resamples, len(arr)))
    rates = arr[idx, 0].sum(axis=1) / arr[idx, 1].sum(axis=1)
    low, high = np.quantile(rates, [0.025, 0.975])
    return float(low), float(high)


def _win_matrix(n_items: int, wins: Sequence[tuple[int, int]]) -> np.ndarray:
    m = np.zeros((n_items, n_items))
    for winner, loser in wins:
        m[winner, loser] += 1
    return m


def _fit_dense(wins: np.ndarray, alpha: float) -> np.ndarray:
    import choix

    if wins.sum() == 0:
        return np.zeros(len(wins))
    return np.asarray(choix.ilsr_pairwise_dense(wins, alpha=alpha), dtype=float)


def bradley_terry(n_items: int, wins: Sequence[tuple[int, int]], alpha: float = 0.01) -> np.ndarray:
    """Bradley-Terry log-strengths (mean 0) from (winner, loser) index pairs, by ``choix``'s
    iterative Luce spectral ranking (on the matrix of win counts) with a small regularisation
    ``alpha`` (keeps an item that always wins or always loses finite)."""
    if n_items < 2 or not wins:
        return np.zeros(n_items)
    return _fit_dense(_win_matrix(n_items, wins), alpha)


def bradley_terry_bootstrap(n_items: int, wins_by_participant: Sequence[Sequence[tuple[int, int]]],
                            resamples: int = 200, seed: int = BOOTSTRAP_SEED,
                            alpha: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scores from all choices and a 95% percentile interval per item from participant
    resamples (each participant's (winner, loser) list kept together)."""
    people = [_win_matrix(n_items, w) for w in wins_by_participant if w]
    if n_items < 2 or not people:
        nan = np.full(n_items, np.nan)
        return np.zeros(n_items), nan, nan
    stack = np.stack(people)
    score = _fit_dense(stack.sum(axis=0), alpha)
    rng = np.random.default_rng(seed)
    boots = np.empty((resamples, n_items))
    for b in range(resamples):
        pick = rng.integers(0, len(people), size=len(people))
        boots[b] = _fit_dense(stack[pick].sum(axis=0), alpha)
    low, high = np.quantile(boots, [0.025, 0.975], axis=0)
    return score, low, high


def majority_share(k: int, n: int) -> float:
    """Share of the judgements of one pair that agree with its majority (0.5 on a tie)."""
    if n <= 0:
        return math.nan
    return max(k, n - k) / n
