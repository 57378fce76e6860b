"""Balance and no-repeat properties of the group drawing, over many simulated participants."""

import random
from collections import Counter

import pytest

from study_app.assignment import balanced_sides, draw_group, draw_pairs


def simulate(n_pairs, n_participants, group_size, groups_each, seed=0, interleave=True):
    rng = random.Random(seed)
    counts = {f"p{i}": 0 for i in range(n_pairs)}
    seen = {u: set() for u in range(n_participants)}
    groups = []
    # Participants take their groups interleaved (as concurrent participants would).
    order = [u for _ in range(groups_each) for u in range(n_participants)] if interleave else \
        [u for u in range(n_participants) for _ in range(groups_each)]
    for u in order:
        g = draw_group(counts, seen[u], group_size, rng)
        for t in g:
            assert t.pair not in seen[u], "a participant was given a pair twice"
            seen[u].add(t.pair)
            counts[t.pair] += 1
        groups.append((u, g))
    return counts, seen, groups


@pytest.mark.parametrize("interleave", [True, False])
def test_balance_and_no_repeats_paper_scale(interleave):
    # The paper's scale: 40 participants x 10 groups x 30 trials over 600 pairs.
    counts, seen, groups = simulate(600, 40, 30, 10, seed=1, interleave=interleave)
    assert sum(counts.values()) == 40 * 10 * 30
    # Every pair is judged 20 times, give or take one where the no-repeat rule forced a choice
    # late in the run (interleaved participants); taken one after another, exactly 20.
    values = list(counts.values())
    assert max(values) - min(values) <= (2 if interleave else 0)
    assert sum(v == 20 for v in values) >= 0.9 * len(values)
    for u, s in seen.items():
        assert len(s) == 300
    for _, g in groups:
        assert len(g) == 30
        assert len({t.pair for t in g}) == 30


def test_small_pool_groups_shrink_and_stop():
    # 45 pairs, groups of 30: second group has 15, then nothing is left for that participant.
    counts, seen, groups = simulate(45, 7, 30, 3, seed=2)
    sizes = Counter()
    for u, g in groups:
        sizes[u] += len(g)
    assert all(v == 45 for v in sizes.values())
    assert max(counts.values()) == min(counts.values()) == 7


def test_balance_when_pairs_exceed_judgements():
    counts, _, _ = simulate(1000, 13, 30, 2, seed=3)
    assert max(counts.values()) - min(counts.values()) <= 1


def test_sides_balanced_and_random():
    rng = random.Random(5)
    for n in range(0, 40):
        s = balanced_sides(n, rng)
        assert len(s) == n
        assert abs(sum(s) - (n - sum(s))) <= 1
    # Order varies between groups.
    assert len({tuple(balanced_sides(30, rng)) for _ in range(20)}) > 15


def test_shuffled_order():
    rng = random.Random(6)
    counts = {i: 0 for i in range(30)}
    orders = {tuple(t.pair for t in draw_group(counts, (), 30, rng)) for _ in range(10)}
    assert len(orders) == 10


def test_catch_trials_inserted():
    rng = random.Random(7)
    counts = {i: 0 for i in range(40)}
    g = draw_group(counts, (), 30, rng, catch_pool=list(range(40)), catch_trials=3)
    assert len(g) == 33
    assert sum(t.is_catch for t in g) == 3
    assert len({t.pair for t in g if not t.is_catch}) == 30


def test_draw_pairs_rejects_negative():
    with pytest.raises(ValueError):
        draw_pairs({1: 0}, (), -1, random.Random())
