"""Statistics of k methods (``study_app.ranking``): scripted participants whose choices follow a
known order get it back from Bradley-Terry, every cell counts exactly the choices made, the
intervals and adjustments equal their definitions."""
from __future__ import annotations

import csv
import io
import itertools
import math

import numpy as np
import pytest
from scipy.stats import binomtest

from study_app.ranking import (MethodChoice, TARGET_HALF_WIDTH, clustered_interval, holm,
                               matrix_csv, participants_needed, rank_methods, ranking_png,
                               scores_csv)

METHODS = ("lasst", "remesh", "texpaint", "text2mesh")
TRUE_ORDER = ["texpaint", "lasst", "text2mesh", "remesh"]


def scripted(participants: int = 24, seed: int = 0):
    """Participants who each see every pair of every scene once and choose by Bradley-Terry
    strengths that follow ``TRUE_ORDER``; returns the choices and the count of each
    (winner, loser) made."""
    strength = {m: s for m, s in zip(TRUE_ORDER, (1.2, 0.4, -0.4, -1.2))}
    rng = np.random.default_rng(seed)
    choices, made = [], {}
    for person in range(participants):
        for scene in ("scene0470_00", "3rscan_a3"):
            for a, b in itertools.combinations(METHODS, 2):
                p_a = 1 / (1 + math.exp(strength[b] - strength[a]))
                winner, loser = (a, b) if rng.random() < p_a else (b, a)
                choices.append(MethodChoice(f"P{person}", winner, loser, scene, "wooden floor"))
                made[(winner, loser)] = made.get((winner, loser), 0) + 1
    return choices, made


def test_the_known_order_comes_back_and_every_cell_counts_the_choices():
    choices, made = scripted()
    r = rank_methods(METHODS, choices)
    assert r.order == TRUE_ORDER
    wins = r.wins()
    for i, a in enumerate(METHODS):
        for j, b in enumerate(METHODS):
            if i != j:
                assert wins[i, j] == made.get((a, b), 0), (a, b)
                cell = r.cells[(a, b)]
                assert cell.n == made.get((a, b), 0) + made.get((b, a), 0) == 48
                test = binomtest(cell.wins, cell.n, 0.5)
                ci = test.proportion_ci(method="wilson")
                assert cell.p_value == pytest.approx(test.pvalue)
                assert (cell.wilson_low, cell.wilson_high) == pytest.approx((ci.low, ci.high))
    assert r.choices == len(choices) and r.participants == 24
    # Each scene's matrix counts that scene's choices only.
    for scene, cells in r.by_scene.items():
        for (a, b), cell in cells.items():
            assert cell.wins == sum(1 for c in choices if c.scene == scene and c.winner == a
                                    and c.loser == b)
    # The top method's interval lies above the bottom one's.
    at = {m: i for i, m in enumerate(METHODS)}
    assert r.score_low[at["texpaint"]] > r.score_high[at["remesh"]]


def test_holm_is_the_step_down_adjustment():
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, math.nan]) [0] == 0.5 and math.isnan(holm([0.5, math.nan])[1])
    choices, _ = scripted(participants=6)
    r = rank_methods(METHODS, choices)
    pairs = [(a, b) for i, a in enumerate(METHODS) for b in METHODS[i + 1:]]
    assert [r.cells[p].p_holm for p in pairs] == pytest.approx(
        holm([r.cells[p].p_value for p in pairs]))


def test_the_clustered_interval_widens_when_participants_disagree():
    agree = [(5, 10)] * 20                        # everyone at 50 %
    split = [(10, 10)] * 10 + [(0, 10)] * 10      # half always A, half never
    lo_a, hi_a, half_a = clustered_interval(agree)
    lo_s, hi_s, half_s = clustered_interval(split)
    assert half_a == pytest.approx(0.0, abs=1e-12)
    # Half never and half always: the unit is the participant, 20 of them, not 200 choices.
    assert half_s == pytest.approx(1.959963984540054 * math.sqrt(20 / 19 * 20 * 25) / 200)
    assert (lo_s, hi_s) == pytest.approx((0.5 - half_s, 0.5 + half_s))
    assert math.isnan(clustered_interval([(3, 4)])[2])


def test_participants_needed_reaches_five_points():
    rng = np.random.default_rng(3)
    pool = [(int(k), 8) for k in rng.binomial(8, rng.uniform(0.2, 0.8, 12))]
    _, _, half = clustered_interval(pool)
    assert half > TARGET_HALF_WIDTH
    needed = participants_needed(half, len(pool))
    assert needed > 0
    # As many participants again as were seen, with the same spread, make it.
    total = len(pool) + needed
    grown = (pool * (total // len(pool) + 1))[:total]
    assert clustered_interval(grown)[2] <= TARGET_HALF_WIDTH + 0.002
    fewer = (pool * (total // len(pool) + 1))[:total - max(2, needed // 3)]
    assert clustered_interval(fewer)[2] > TARGET_HALF_WIDTH
    assert participants_needed(0.01, 30) == 0 and participants_needed(math.nan, 1) is None


def test_csv_is_guarded_and_complete_and_the_png_draws():
    from PIL import Image

    choices, _ = scripted(participants=4)
    odd = [MethodChoice(c.participant, "=cmd()" if c.winner == "remesh" else c.winner,
                        "=cmd()" if c.loser == "remesh" else c.loser, c.scene, c.prompt)
           for c in choices]
    methods = tuple("=cmd()" if m == "remesh" else m for m in METHODS)
    r = rank_methods(methods, odd)
    rows = list(csv.DictReader(io.StringIO(matrix_csv(r))))
    overall = [row for row in rows if row["context"] == "all"]
    assert len(overall) == 12 and {row["context"] for row in rows} == {
        "all", "scene:scene0470_00", "scene:3rscan_a3", "prompt:wooden floor"}
    assert any(row["method_a"] == "'=cmd()" for row in rows)
    assert all(not row["method_a"].startswith("=") for row in rows)
    scores = list(csv.DictReader(io.StringIO(scores_csv(r))))
    assert [s["rank"] for s in scores] == ["1", "2", "3", "4"]
    png = ranking_png(r)
    assert Image.open(io.BytesIO(png)).size[0] > 300


def test_choices_outside_the_methods_are_refused():
    with pytest.raises(ValueError, match="outside the study's"):
        rank_methods(("a", "b"), [MethodChoice("P", "a", "c")])
    with pytest.raises(ValueError, match="two or more distinct"):
        rank_methods(("a", "a"), [])
