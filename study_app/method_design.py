"""The pairs of a study over methods, from the results each method has (pure: no database).

``available`` is, per context (a scene and its prompts), each method's results there (ids,
oldest first). Pairs are every two of the study's methods within one context, or each method
against a named ``reference``; a method with several results in a context (several seeds) is
paired result by result, the i-th with the i-th, as far as both have one. A context lacking a
method gives no pair with it; :func:`design_summary` says where.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Mapping, Sequence


@dataclass(frozen=True)
class MethodPair:
    context: str
    method_a: str
    result_a: str
    method_b: str
    result_b: str


def _check(methods: Sequence[str], reference: str | None) -> None:
    if len(set(methods)) != len(methods) or len(methods) < 2:
        raise ValueError(f"a study over methods names two or more distinct methods, got "
                         f"{list(methods)}")
    if reference is not None and reference not in methods:
        raise ValueError(f"the reference {reference!r} is not one of the study's methods "
                         f"({', '.join(methods)})")


def method_pairs(available: Mapping[str, Mapping[str, Sequence[str]]], methods: Sequence[str],
                 reference: str | None = None) -> list[MethodPair]:
    """Every pair of the design, contexts in order, methods in the order given."""
    _check(methods, reference)
    if reference is None:
        couples = list(itertools.combinations(methods, 2))
    else:
        couples = [(m, reference) for m in methods if m != reference]
    out = []
    for context in sorted(available):
        there = available[context]
        for a, b in couples:
            for ra, rb in zip(there.get(a, ()), there.get(b, ())):
                out.append(MethodPair(context, a, ra, b, rb))
    return out


def design_summary(available: Mapping[str, Mapping[str, Sequence[str]]], methods: Sequence[str],
                   reference: str | None = None) -> dict:
    """What the study form shows before the study opens: the pairs, per couple of methods, and
    the contexts where a method has no result (so its pairs there are missing)."""
    pairs = method_pairs(available, methods, reference)
    per_couple: dict[str, int] = {}
    for p in pairs:
        key = f"{p.method_a} vs {p.method_b}"
        per_couple[key] = per_couple.get(key, 0) + 1
    missing = {m: sorted(c for c in available if not available[c].get(m)) for m in methods}
    return {"pairs": len(pairs), "per_couple": per_couple,
            "contexts": len([c for c in available if any(available[c].get(m) for m in methods)]),
            "missing": {m: c for m, c in missing.items() if c}}
