"""Whether the study's pool of results can fill its design without showing a participant any
result (a job's room) twice: simulated with the real draw (``study_app.assignment``) for one
participant, before anyone starts."""
from __future__ import annotations

import random
from typing import Any

from sqlalchemy import case, func, select
from sqlalchemy.orm import Session

from study_app import assignment
from study_app.models import Pair, Participant, Study, Trial

SIMULATION_SEED = 20251224


def draw_pool(session: Session, study: Study) -> assignment.Pool:
    """The study's pairs for the draw: each pair's two results (their asset tokens), its
    comparison, and how often its A has been on the left rather than the right so far."""
    rows = session.execute(select(Pair.id, Pair.asset_a, Pair.asset_b, Pair.comparison_id)
                           .where(Pair.study_id == study.id)).all()
    excess = dict(session.execute(
        select(Trial.pair_id, func.sum(case((Trial.a_on_left.is_(True), 1), else_=-1)))
        .join(Participant, Trial.participant_id == Participant.id)
        .where(Participant.study_id == study.id, Participant.is_preview.is_(False),
               Trial.is_catch.is_(False))
        .group_by(Trial.pair_id)).all())
    return assignment.Pool(results={r.id: (r.asset_a, r.asset_b) for r in rows},
                           comparison={r.id: r.comparison_id for r in rows},
                           left_excess={k: int(v) for k, v in excess.items()})


def simulate_participant(pool: assignment.Pool, group_size: int, groups: int,
                         catch_trials: int, seed: int = SIMULATION_SEED) -> dict[str, Any]:
    """One participant's groups from a fresh pool: trials per group, and results shown again."""
    rng = random.Random(seed)
    counts = {p: 0 for p in pool.results}
    seen: set = set()
    shown: dict = {}
    sizes, in_group = [], 0
    for _ in range(groups):
        drawn = assignment.draw_group(counts, seen, group_size, rng, catch_pool=sorted(counts),
                                      catch_trials=catch_trials, pool=pool, seen_results=shown)
        if not drawn:
            break
        sizes.append(sum(not t.is_catch for t in drawn))
        group_rooms: list = []
        for t in drawn:
            a, b = pool.results[t.pair]
            rooms = ((b if t.catch_shows_b else a),) if t.is_catch else (a, b)
            group_rooms += rooms
            for r in rooms:
                shown[r] = shown.get(r, 0) + 1
            if not t.is_catch:
                seen.add(t.pair)
        in_group += len(group_rooms) - len(set(group_rooms))
    return {"group_trials": sizes, "trials": sum(sizes), "repeats_in_group": in_group,
            "shows": sum(shown.values()), "repeats": sum(n - 1 for n in shown.values())}


def repeat_report(session: Session, study: Study) -> tuple[dict[str, Any], list[str]]:
    """The numbers and, where the pool is too small for the design, a warning that says what
    would fix it."""
    pool = draw_pool(session, study)
    results = {r for pair in pool.results.values() for r in pair}
    sim = simulate_participant(pool, study.group_size, study.groups_per_participant,
                               study.catch_trials)
    # A group holds at most one pair per result: about half the results, fewer when pairs share.
    numbers = {"pairs": len(pool.results), "distinct_results": len(results),
               "trials_per_participant": sim["trials"],
               "group_trials": sim["group_trials"],
               "results_shown_per_participant": sim["shows"],
               "repeats_per_participant": sim["repeats"],
               "catch_repeats_in_group": sim["repeats_in_group"]}
    warnings = []
    short = [n for n in sim["group_trials"] if n < study.group_size]
    if pool.results and short:
        warnings.append(
            f"no result may appear twice in a group, and the {len(results)} distinct results of "
            f"{len(pool.results)} pairs fill groups of only {min(short)} regular trials instead "
            f"of {study.group_size}: add seeds, scenes or prompts, or make the groups smaller")
    if sim["repeats_in_group"]:
        warnings.append(
            f"catch trials: the groups show all {len(results)} distinct results already, so "
            f"{sim['repeats_in_group']} catch trial(s) per participant show a result their "
            "group also shows: add seeds, scenes or prompts, or use fewer catch trials")
    if sim["repeats"]:
        warnings.append(
            f"a participant sees {sim['shows']} results over {len(sim['group_trials'])} "
            f"group(s) ({sim['trials']} trials and {study.catch_trials} catch trial(s) per "
            f"group) but the study has {len(results)} distinct results: expect "
            f"{sim['repeats']} repeated showings per participant, in later groups; add seeds, "
            "scenes or prompts, or use fewer groups per participant")
    return numbers, warnings
