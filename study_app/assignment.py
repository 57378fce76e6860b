"""Balanced drawing of trial groups.

A participant's next group takes, among the pairs the participant has never been assigned, the
least-assigned (balance over participants), among equals those whose results they have seen
least in earlier groups, ties at random; a pair joins the group only if neither of its results is in the
group already, so no result (a job's room) is shown twice in one group and, as far as the pool
allows, not twice to one participant. Inside the group, each comparison's A is on the left in
half of its trials (the odd one by a coin), the pairs shown with A on the left more often so far
(over all participants) getting A on the right. Catch trials show a result the group has not
shown. Counting assignments rather than answers keeps concurrent participants from all drawing
the same under-judged pairs; the service runs this inside a transaction that holds a lock on the
study row (see ``services.participation.draw_next_group``).

Everything here is pure (no database) so it can be tested over many simulated participants.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Hashable, Iterable, Mapping, Sequence


@dataclass(frozen=True)
class DrawnTrial:
    pair: Hashable
    a_on_left: bool
    is_catch: bool = False
    # A catch trial shows the pair's B result (False: its A result) against the original.
    catch_shows_b: bool = False


@dataclass(frozen=True)
class Pool:
    """What the repeat and side rules need to know of the study's pairs.

    ``results``: pair -> (A's result, B's result), any hashable naming the room shown;
    ``comparison``: pair -> its comparison; ``left_excess``: pair -> trials so far (all
    participants) with A on the left minus those with A on the right.
    """

    results: Mapping[Hashable, tuple[Hashable, Hashable]]
    comparison: Mapping[Hashable, Hashable] = field(default_factory=dict)
    left_excess: Mapping[Hashable, int] = field(default_factory=dict)


def draw_pairs(counts: Mapping[Hashable, int], seen: Iterable[Hashable], size: int,
               rng: random.Random, pool: Pool | None = None,
               seen_results: Mapping[Hashable, int] | None = None) -> list[Hashable]:
    """Up to ``size`` pairs not in ``seen``, the least-assigned first; with ``pool``, no two
    sharing a result and, among equally assigned ones, those whose results the participant saw
    least (``seen_results``: result -> times shown before) first."""
    if size < 0:
        raise ValueError("size must be >= 0")
    seen = set(seen)
    seen_results = seen_results or {}
    candidates = [p for p in counts if p not in seen]

    def repeats(p) -> int:
        return sum(seen_results.get(r, 0) for r in pool.results[p]) if pool else 0
    keyed = sorted((counts[p], repeats(p), rng.random(), i) for i, p in enumerate(candidates))
    chosen, used = [], set()
    for *_, i in keyed:
        if len(chosen) == size:
            break
        p = candidates[i]
        shown = set(pool.results[p]) if pool else set()
        if shown & used:
            continue
        chosen.append(p)
        used |= shown
    return chosen


def balanced_sides(n: int, rng: random.Random) -> list[bool]:
    """``n`` values for "A is on the left": floor(n/2) or ceil(n/2) True, in random order."""
    half = n // 2
    sides = [True] * half + [False] * half
    if n % 2:
        sides.append(rng.random() < 0.5)
    rng.shuffle(sides)
    return sides


def comparison_sides(pairs: Sequence[Hashable], rng: random.Random,
                     pool: Pool | None = None) -> dict[Hashable, bool]:
    """"A is on the left" per pair: within each comparison floor(n/2) or ceil(n/2) of its pairs,
    those shown with A on the left least so far getting it."""
    if pool is None:
        return dict(zip(pairs, balanced_sides(len(pairs), rng)))
    by_comparison: dict[Hashable, list[Hashable]] = {}
    for p in pairs:
        by_comparison.setdefault(pool.comparison.get(p), []).append(p)
    out = {}
    for members in by_comparison.values():
        n_left = len(members) // 2 + (len(members) % 2 and rng.random() < 0.5)
        order = sorted(members, key=lambda p: (pool.left_excess.get(p, 0), rng.random()))
        out.update({p: k < n_left for k, p in enumerate(order)})
    return out


def draw_group(counts: Mapping[Hashable, int], seen: Iterable[Hashable], size: int,
               rng: random.Random, catch_pool: Sequence[Hashable] = (),
               catch_trials: int = 0, pool: Pool | None = None,
               seen_results: Mapping[Hashable, int] | None = None) -> list[DrawnTrial]:
    """A shuffled group: up to ``size`` regular trials plus ``catch_trials`` catch trials.

    Catch trials are drawn from ``catch_pool`` (pairs; with ``pool``, either result of a pair
    whose result is not in the group yet, each result once) and placed at random positions;
    their sides are balanced separately. Returns ``[]`` when the participant has been assigned
    every pair already.
    """
    pairs = draw_pairs(counts, seen, size, rng, pool, seen_results)
    if not pairs:
        return []
    sides = comparison_sides(pairs, rng, pool)
    trials = [DrawnTrial(p, sides[p]) for p in pairs]
    if catch_trials and catch_pool:
        trials += _catch_trials(pairs, catch_pool, catch_trials, rng, pool, seen_results or {})
    rng.shuffle(trials)
    return trials


def _catch_trials(pairs, catch_pool, n, rng, pool, seen_results) -> list[DrawnTrial]:
    if pool is None:
        chosen = [(p, False) for p in rng.sample(list(catch_pool), min(n, len(catch_pool)))]
    else:
        # Results the group does not show first (then those the participant saw least); a
        # pool too small for that repeats one rather than dropping the catch trial.
        used = {r for p in pairs for r in pool.results[p]}
        options: dict[Hashable, tuple[Hashable, bool]] = {}
        for p in catch_pool:
            for shows_b, r in enumerate(pool.results[p]):
                options.setdefault(r, (p, bool(shows_b)))
        keyed = sorted(((r in used), seen_results.get(r, 0), rng.random(), i)
                       for i, r in enumerate(options))
        names = list(options)
        chosen = [options[names[i]] for *_, i in keyed[:n]]
    return [DrawnTrial(p, s, True, b) for (p, b), s in zip(chosen, balanced_sides(len(chosen), rng))]
