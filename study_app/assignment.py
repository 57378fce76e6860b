"""Balanced drawing of trial groups.

A participant's next group takes the pairs that have been *assigned* least often so far among
those the participant has never been assigned, ties broken at random, then shuffles them and
balances the left/right position of setting A inside the group (half of the trials show A on the
left, the odd one out decided by a coin). Counting assignments rather than answers keeps
concurrent participants from all drawing the same under-judged pairs; the service runs this
inside a transaction that holds a lock on the study row, so two participants never draw from
the same stale counts (see ``services.participation.draw_next_group``).

Everything here is pure (no database) so it can be tested over many simulated participants.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Hashable, Iterable, Mapping, Sequence


@dataclass(frozen=True)
class DrawnTrial:
    pair: Hashable
    a_on_left: bool
    is_catch: bool = False


def draw_pairs(counts: Mapping[Hashable, int], seen: Iterable[Hashable], size: int,
               rng: random.Random) -> list[Hashable]:
    """The ``size`` least-assigned pairs not in ``seen`` (fewer if not enough are left)."""
    if size < 0:
        raise ValueError("size must be >= 0")
    seen = set(seen)
    candidates = [p for p in counts if p not in seen]
    keyed = [(counts[p], rng.random(), i) for i, p in enumerate(candidates)]
    keyed.sort()
    return [candidates[i] for _, _, i in keyed[:size]]


def balanced_sides(n: int, rng: random.Random) -> list[bool]:
    """``n`` values for "A is on the left": floor(n/2) or ceil(n/2) True, in random order."""
    half = n // 2
    sides = [True] * half + [False] * half
    if n % 2:
        sides.append(rng.random() < 0.5)
    rng.shuffle(sides)
    return sides


def draw_group(counts: Mapping[Hashable, int], seen: Iterable[Hashable], size: int,
               rng: random.Random, catch_pool: Sequence[Hashable] = (),
               catch_trials: int = 0) -> list[DrawnTrial]:
    """A shuffled group: up to ``size`` regular trials plus ``catch_trials`` catch trials.

    Catch trials are drawn (without repetition inside the group) from ``catch_pool`` and placed
    at random positions; their sides are balanced separately. Returns ``[]`` when the
    participant has been assigned every pair already.
    """
    pairs = draw_pairs(counts, seen, size, rng)
    if not pairs:
        return []
    trials = [DrawnTrial(p, s) for p, s in zip(pairs, balanced_sides(len(pairs), rng))]
    if catch_trials and catch_pool:
        chosen = rng.sample(list(catch_pool), min(catch_trials, len(catch_pool)))
        trials += [DrawnTrial(p, s, True) for p, s in zip(chosen, balanced_sides(len(chosen), rng))]
    rng.shuffle(trials)
    return trials
