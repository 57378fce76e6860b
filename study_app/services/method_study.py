"""A study over methods: its pairs are results of the named methods (uploaded ones and lasst's
jobs) within one context (a scene and its prompts), every two of them or each against a named
reference (``study_app.method_design``); one comparison per couple of methods, named
``A vs B`` with ``{"method": A}`` against ``{"method": B}``, so that groups, leases, catch
trials, practice, consent, the platforms and Table 1 work as for any study. Its ranking
(``study_app.ranking``) is read from the same choices, after the same exclusion rule.
"""
from __future__ import annotations

import json
from collections import defaultdict
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.errors import Invalid
from server.core.models import Scene
from server.results.methods import scene_methods
from study_app.method_design import design_summary, method_pairs
from study_app.models import Asset, Comparison, Pair, Study, new_token
from study_app.services.pairs import context_key, prompt_text
from study_app.services.studies import DEFAULT_CONSENT

METHOD_KEY = "method"


def available(session: Session, scene_ids: list[str] | None = None
              ) -> tuple[dict[str, dict[str, list[str]]], dict[str, tuple[str, dict, str]],
                         dict[str, str]]:
    """(per context: method -> source ids, per context: (scene id, prompts, its key), per
    source id: "job" or "result") over the given scenes (None: every scene)."""
    ids = scene_ids if scene_ids else list(session.scalars(select(Scene.id).order_by(Scene.id)))
    by_context: dict[str, dict[str, list[str]]] = defaultdict(dict)
    contexts: dict[str, tuple[str, dict, str]] = {}
    kinds: dict[str, str] = {}
    for scene_id in ids:
        for m in scene_methods(session, scene_id):
            for key, sources in m.by_context.items():
                context = f"{scene_id}|{key}"
                by_context[context][m.method] = list(sources)
                contexts[context] = (scene_id, json.loads(key), key)
                for s in sources:
                    kinds[s] = "job" if m.kind == "lasst" else "result"
    return by_context, contexts, kinds


def _asset(session: Session, study: Study, **source: str) -> str:
    (column, value), = source.items()
    token = session.scalar(select(Asset.token).where(Asset.study_id == study.id,
                                                     getattr(Asset, column) == value))
    if token:
        return token
    asset = Asset(token=new_token(), study_id=study.id, **source)
    session.add(asset)
    session.flush()
    return asset.token


def create_method_study(session: Session, spec: Any, dry_run: bool = False
                        ) -> tuple[Study, dict[str, Any]]:
    """A study over ``spec.methods`` (a ``MethodStudyCreate``) with its pairs; (study, the
    design summary). ``Invalid`` for a method with no result, or a design of no pair."""
    methods = list(spec.methods)
    by_context, contexts, kinds = available(session, spec.scene_ids)
    known = {m for there in by_context.values() for m in there}
    unknown = [m for m in methods if m not in known]
    if unknown:
        raise Invalid(f"no results of method(s) {', '.join(unknown)} on "
                      f"{'these scenes' if spec.scene_ids else 'any scene'}; methods with "
                      f"results: {', '.join(sorted(known)) or 'none'}")
    try:
        pairs = method_pairs(by_context, methods, spec.reference)
        summary = design_summary(by_context, methods, spec.reference)
    except ValueError as exc:
        raise Invalid(str(exc)) from None
    if not pairs:
        raise Invalid("these methods share no context (a scene with the same prompts): no pair "
                      "to show; upload results of the same scenes and prompts")
    couples = list(dict.fromkeys((p.method_a, p.method_b) for p in pairs))
    comps = [Comparison(position=i, name=f"{a} vs {b}", setting_a={METHOD_KEY: a},
                        setting_b={METHOD_KEY: b}) for i, (a, b) in enumerate(couples)]
    study = Study(
        name=spec.name, title=spec.title, consent_text=spec.consent_text or DEFAULT_CONSENT,
        group_size=spec.group_size, groups_per_participant=spec.groups_per_participant,
        catch_trials=spec.catch_trials, exclusion_enabled=spec.exclusion.enabled,
        max_catch_failure_rate=spec.exclusion.max_catch_failure_rate,
        completion_code=spec.completion_code, comparisons=comps,
        lease_minutes=spec.lease_minutes, platform=spec.platform,
        completion_url=spec.completion_url, return_url=spec.return_url, status="open",
        methods={"methods": methods, "reference": spec.reference})
    session.add(study)
    session.flush()
    comp_of = {(c.setting_a[METHOD_KEY], c.setting_b[METHOD_KEY]): c for c in comps}
    for i, p in enumerate(pairs):
        scene_id, prompts, key = contexts[p.context]
        side = {}
        for letter, method, ident in (("a", p.method_a, p.result_a), ("b", p.method_b, p.result_b)):
            if kinds[ident] == "job":
                side[f"job_{letter}_id"] = ident
                side[f"asset_{letter}"] = _asset(session, study, job_id=ident)
            else:
                side[f"result_{letter}_id"] = ident
                side[f"asset_{letter}"] = _asset(session, study, result_id=ident)
        session.add(Pair(study_id=study.id, comparison_id=comp_of[(p.method_a, p.method_b)].id,
                         scene_id=scene_id, prompt=prompt_text(prompts),
                         context_key=context_key(scene_id, prompts, [], {"pair": i}),
                         asset_original=_asset(session, study, scene_id=scene_id), **side))
    session.flush()
    if not dry_run:
        session.commit()
    return study, summary


def ranking_of(session: Session, study: Study, apply_exclusion: bool | None = None):
    """The study's ``study_app.ranking.Ranking`` over its methods, from its regular choices
    (catch trials and previews left out), after the exclusion rule."""
    from study_app.ranking import MethodChoice, rank_methods
    from study_app.services.results import _choice_records, participant_quality

    if not study.methods:
        raise Invalid(f"study {study.id!r} compares settings, not methods: its results are "
                      "Table 1 (GET /studies/{id}/results)")
    records = _choice_records(session, study)
    quality = participant_quality(session, study, records, apply_exclusion)
    excluded = {q["participant"] for q in quality if q["excluded"]}
    comps = {c.id: (c.setting_a[METHOD_KEY], c.setting_b[METHOD_KEY])
             for c in study.comparisons}
    names = dict(session.execute(select(Scene.id, Scene.name).where(
        Scene.id.in_({r["scene"] for r in records}))).all())
    choices = []
    for r in records:
        if r["is_catch"] or r["participant"] in excluded:
            continue
        a, b = comps[r["comparison_id"]]
        winner, loser = (a, b) if r["chose_a"] else (b, a)
        choices.append(MethodChoice(r["participant"], winner, loser,
                                    names.get(r["scene"]) or r["scene"], r["prompt"]))
    return rank_methods(study.methods["methods"], choices)
