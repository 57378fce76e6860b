"""Statistics of a study over k methods, from its choices alone (no web, no database).

A choice is one participant's answer to one trial: the two methods shown, the one chosen, and
the trial's context (scene and prompt). From the choices:

* the k x k preference matrix: for every two methods i and j, how often i was chosen over j
  (``wins``), of how many trials that showed both (``n``), the rate, its Wilson 95 % interval
  and its participant-clustered 95 % interval, and the exact two-sided binomial p against 0.5,
  Holm-adjusted across the k (k - 1) / 2 pairs;
* Bradley-Terry scores (``choix``, through ``study_app.stats``) with 95 % intervals from
  resampling participants, and the ranking they imply;
* the same matrix per scene and per prompt;
* per pair, how many further participants its clustered interval needs to be no wider than
  +/- 5 points, from the variance seen so far.

The clustered interval treats a participant as the unit: with participant c's wins ``k_c`` in
``n_c`` trials of the pair and the pooled rate p = sum k_c / sum n_c, its variance is
C / (C - 1) * sum (k_c - p n_c)^2 / (sum n_c)^2 over the C participants who saw the pair (the
cluster-robust, "sandwich" estimate of a ratio), and the interval p +/- 1.96 sd, clipped to
[0, 1]. Its half-width falls as 1 / sqrt(C), so the participants needed for a half-width h are
C (w / h)^2, w the half-width now.
"""
from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from study_app.stats import bradley_terry_bootstrap, preference

#: The half-width a comparison's clustered interval should reach (5 percentage points).
TARGET_HALF_WIDTH = 0.05
Z95 = 1.959963984540054


@dataclass(frozen=True)
class MethodChoice:
    """One answer: ``participant`` chose ``winner`` over ``loser`` in a trial of ``scene`` and
    ``prompt``."""

    participant: str
    winner: str
    loser: str
    scene: str = ""
    prompt: str = ""


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment (family-wise error) of ``p_values``; nan stays nan."""
    idx = [i for i, p in enumerate(p_values) if not math.isnan(p)]
    order = sorted(idx, key=lambda i: p_values[i])
    out = [math.nan] * len(p_values)
    running = 0.0
    m = len(order)
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        out[i] = running
    return out


def clustered_interval(per_participant: Sequence[tuple[int, int]]) -> tuple[float, float, float]:
    """(low, high, half-width) of the participant-clustered 95 % interval of the pooled rate
    (see the module's docstring); nan when fewer than two participants saw the pair."""
    arr = np.asarray([(k, n) for k, n in per_participant if n > 0], dtype=float).reshape(-1, 2)
    if len(arr) < 2:
        return math.nan, math.nan, math.nan
    total = arr[:, 1].sum()
    p = arr[:, 0].sum() / total
    c = len(arr)
    var = c / (c - 1) * float(((arr[:, 0] - p * arr[:, 1]) ** 2).sum()) / total ** 2
    half = Z95 * math.sqrt(var)
    return max(0.0, p - half), min(1.0, p + half), half


def participants_needed(half_width: float, participants: int,
                        target: float = TARGET_HALF_WIDTH) -> int | None:
    """Further participants for the clustered half-width to reach ``target`` (0 when it has);
    None when it cannot be told yet (fewer than two participants, or no spread seen)."""
    if math.isnan(half_width) or participants < 2:
        return None
    if half_width <= target:
        return 0
    return max(0, math.ceil(participants * (half_width / target) ** 2) - participants)


@dataclass(frozen=True)
class PairCell:
    """Method ``a`` against method ``b``: ``wins`` of ``a`` in ``n`` trials showing both."""

    a: str
    b: str
    wins: int
    n: int
    rate: float
    wilson_low: float
    wilson_high: float
    clustered_low: float
    clustered_high: float
    p_value: float
    p_holm: float
    participants: int
    participants_needed: int | None

    def to_dict(self) -> dict:
        def clean(x):
            return None if isinstance(x, float) and math.isnan(x) else x
        return {k: clean(getattr(self, k)) for k in self.__dataclass_fields__}


def _cells(methods: Sequence[str], choices: Sequence[MethodChoice]) -> dict[tuple[str, str], PairCell]:
    index = {m: i for i, m in enumerate(methods)}
    wins: dict[tuple[str, str], dict[str, list[int]]] = defaultdict(lambda: defaultdict(lambda: [0, 0]))
    for ch in choices:
        if ch.winner not in index or ch.loser not in index or ch.winner == ch.loser:
            raise ValueError(f"a choice names methods outside the study's: {ch.winner!r} over "
                             f"{ch.loser!r} (methods: {', '.join(methods)})")
        a, b = sorted((ch.winner, ch.loser), key=index.get)
        tally = wins[(a, b)][ch.participant]
        tally[0] += ch.winner == a
        tally[1] += 1
    pairs = [(a, b) for i, a in enumerate(methods) for b in methods[i + 1:]]
    raw = {}
    for a, b in pairs:
        people = list(wins[(a, b)].values()) if (a, b) in wins else []
        k = sum(t[0] for t in people)
        n = sum(t[1] for t in people)
        pref = preference(k, n)
        low, high, half = clustered_interval([tuple(t) for t in people])
        raw[(a, b)] = (k, n, pref, low, high, half, len(people))
    adjusted = holm([raw[p][2].p_value for p in pairs])
    out: dict[tuple[str, str], PairCell] = {}
    for (a, b), p_holm in zip(pairs, adjusted):
        k, n, pref, low, high, half, people = raw[(a, b)]
        needed = participants_needed(half, people)
        out[(a, b)] = PairCell(a, b, k, n, pref.rate, pref.ci_low, pref.ci_high, low, high,
                               pref.p_value, p_holm, people, needed)
        mirror = lambda x: 1 - x if not math.isnan(x) else x  # noqa: E731
        out[(b, a)] = PairCell(b, a, n - k, n, mirror(pref.rate), mirror(pref.ci_high),
                               mirror(pref.ci_low), mirror(high), mirror(low), pref.p_value,
                               p_holm, people, needed)
    return out


@dataclass(frozen=True)
class Ranking:
    """The statistics of a study over ``methods`` (see the module's docstring)."""

    methods: tuple[str, ...]
    cells: dict[tuple[str, str], PairCell]
    scores: tuple[float, ...]
    score_low: tuple[float, ...]
    score_high: tuple[float, ...]
    by_scene: dict[str, dict[tuple[str, str], PairCell]]
    by_prompt: dict[str, dict[tuple[str, str], PairCell]]
    choices: int
    participants: int

    @property
    def order(self) -> list[str]:
        """The methods from the highest Bradley-Terry score to the lowest."""
        return [m for _, m in sorted(zip(self.scores, self.methods), key=lambda t: -t[0])]

    def wins(self) -> np.ndarray:
        """``(k, k)`` counts: row i, column j is how often method i was chosen over j."""
        k = len(self.methods)
        m = np.zeros((k, k), dtype=np.int64)
        for i, a in enumerate(self.methods):
            for j, b in enumerate(self.methods):
                if i != j:
                    m[i, j] = self.cells[(a, b)].wins
        return m

    def to_dict(self) -> dict:
        def matrix(cells):
            return [cells[(a, b)].to_dict() for a in self.methods for b in self.methods
                    if a != b]
        return {
            "methods": list(self.methods), "choices": self.choices,
            "participants": self.participants, "order": self.order,
            "bradley_terry": [{"method": m, "score": s, "ci_low": lo, "ci_high": hi, "rank": r}
                              for r, (m, s, lo, hi) in enumerate(sorted(
                                  zip(self.methods, self.scores, self.score_low, self.score_high),
                                  key=lambda t: -t[1]), start=1)],
            "matrix": matrix(self.cells),
            "by_scene": {s: matrix(c) for s, c in self.by_scene.items()},
            "by_prompt": {p: matrix(c) for p, c in self.by_prompt.items()},
        }


def rank_methods(methods: Sequence[str], choices: Iterable[MethodChoice],
                 resamples: int = 200) -> Ranking:
    """Every statistic of the module's docstring for ``methods`` (in the study's order)."""
    methods = tuple(methods)
    if len(set(methods)) != len(methods) or len(methods) < 2:
        raise ValueError(f"a ranking needs two or more distinct methods, got {list(methods)}")
    choices = list(choices)
    index = {m: i for i, m in enumerate(methods)}
    cells = _cells(methods, choices)
    per_person: dict[str, list[tuple[int, int]]] = defaultdict(list)
    for ch in choices:
        per_person[ch.participant].append((index[ch.winner], index[ch.loser]))
    people = sorted(per_person)
    score, low, high = bradley_terry_bootstrap(len(methods), [per_person[p] for p in people],
                                               resamples=resamples)

    def split(key) -> dict[str, dict[tuple[str, str], PairCell]]:
        groups: dict[str, list[MethodChoice]] = defaultdict(list)
        for ch in choices:
            groups[key(ch)].append(ch)
        return {g: _cells(methods, groups[g]) for g in sorted(groups)}

    return Ranking(methods=methods, cells=cells, scores=tuple(float(s) for s in score),
                   score_low=tuple(float(s) for s in low), score_high=tuple(float(s) for s in high),
                   by_scene=split(lambda c: c.scene), by_prompt=split(lambda c: c.prompt),
                   choices=len(choices), participants=len(people))


MATRIX_FIELDS = ("context", "method_a", "method_b", "wins_a", "n", "rate_a", "wilson_low",
                 "wilson_high", "clustered_low", "clustered_high", "p_value", "p_holm",
                 "participants", "participants_needed")
SCORE_FIELDS = ("rank", "method", "bradley_terry", "ci_low", "ci_high")


def matrix_csv(ranking: Ranking) -> str:
    """Every ordered pair of the matrix, overall (context ``all``), then per scene
    (``scene:<name>``) and per prompt (``prompt:<text>``), through the one CSV writer."""
    from lasst.experiments.csvfile import csv_lines

    rows = []
    contexts = [("all", ranking.cells),
                *((f"scene:{s}", c) for s, c in ranking.by_scene.items()),
                *((f"prompt:{p}", c) for p, c in ranking.by_prompt.items())]
    for context, cells in contexts:
        for a in ranking.methods:
            for b in ranking.methods:
                if a == b:
                    continue
                c = cells[(a, b)].to_dict()
                rows.append([context, a, b, c["wins"], c["n"], c["rate"], c["wilson_low"],
                             c["wilson_high"], c["clustered_low"], c["clustered_high"],
                             c["p_value"], c["p_holm"], c["participants"],
                             c["participants_needed"]])
    return csv_lines(MATRIX_FIELDS, rows)


def scores_csv(ranking: Ranking) -> str:
    from lasst.experiments.csvfile import csv_lines

    d = ranking.to_dict()["bradley_terry"]
    return csv_lines(SCORE_FIELDS, [[r["rank"], r["method"], r["score"], r["ci_low"],
                                     r["ci_high"]] for r in d])


def ranking_png(ranking: Ranking) -> bytes:
    """The matrix of rates (row chosen over column, with n) beside the Bradley-Terry scores
    with their intervals, as a PNG (matplotlib's Agg canvas)."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    k = len(ranking.methods)
    fig = Figure(figsize=(4 + 1.1 * k, 0.6 * k + 2.2), dpi=110)
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": [k, 3]})
    rates = np.full((k, k), np.nan)
    for i, a in enumerate(ranking.methods):
        for j, b in enumerate(ranking.methods):
            if i != j and ranking.cells[(a, b)].n:
                rates[i, j] = ranking.cells[(a, b)].rate
    left.imshow(rates, vmin=0, vmax=1, cmap="RdBu")
    for i, a in enumerate(ranking.methods):
        for j, b in enumerate(ranking.methods):
            c = ranking.cells.get((a, b))
            if c is not None and c.n:
                left.text(j, i, f"{100 * c.rate:.0f}%\nn={c.n}", ha="center", va="center",
                          fontsize=7)
    left.set_xticks(range(k), ranking.methods, rotation=30, fontsize=7)
    left.set_yticks(range(k), ranking.methods, fontsize=7)
    left.set_title("row chosen over column", fontsize=8)
    order = ranking.order
    at = {m: i for i, m in enumerate(ranking.methods)}
    ys = np.arange(k)[::-1]
    s = np.array([ranking.scores[at[m]] for m in order])
    lo = np.array([ranking.score_low[at[m]] for m in order])
    hi = np.array([ranking.score_high[at[m]] for m in order])
    err = np.nan_to_num(np.vstack([s - lo, hi - s]), nan=0.0).clip(min=0)
    right.errorbar(s, ys, xerr=err, fmt="o")
    right.set_yticks(ys, order, fontsize=7)
    right.axvline(0, color="grey", lw=0.5)
    right.set_title("Bradley-Terry score (95 % CI)", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
