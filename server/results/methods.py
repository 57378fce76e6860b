"""Which methods have results of a scene, per context (the prompts they were styled with).

A method is an uploaded one (``method_results`` rows, by name) or lasst itself: every succeeded
job of the scene is a result of method ``lasst``, or of its experiment variant's name when an
experiment made it (the name its cell carries), without any upload. A context is one set of
prompts (``{NYU40 name: text}``, as jobs and results both store them): a study pairs methods
within a context.
"""
from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.models import ExperimentJob, Job, MethodResult

#: The method every lasst job outside an experiment is a result of.
LASST_METHOD = "lasst"


def context_key(prompts: dict[str, str]) -> str:
    """One text per set of prompts, whatever their order."""
    return json.dumps(prompts, sort_keys=True, ensure_ascii=False)


@dataclass
class MethodResults:
    """A method's results of one scene: per context, the ids of its results (uploaded) or
    jobs (lasst), oldest first."""

    method: str
    kind: str                      # "uploaded" or "lasst"
    by_context: dict[str, list[str]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"method": self.method, "kind": self.kind,
                "results": sum(len(v) for v in self.by_context.values()),
                "contexts": [{"prompts": json.loads(k), "results": len(v), "ids": v}
                             for k, v in sorted(self.by_context.items())]}


def scene_methods(session: Session, scene_id: str) -> list[MethodResults]:
    """The scene's methods with results, lasst's first, then the uploaded ones by name."""
    found: dict[tuple[str, str], MethodResults] = {}

    def add(method: str, kind: str, prompts: dict[str, str], ident: str) -> None:
        entry = found.setdefault((kind, method), MethodResults(method, kind))
        entry.by_context.setdefault(context_key(prompts), []).append(ident)

    jobs = session.execute(select(Job.id, Job.prompts).where(
        Job.scene_id == scene_id, Job.status == "succeeded").order_by(Job.created_at, Job.id)).all()
    variants: dict[str, str] = defaultdict(str)
    for job_id, variant in session.execute(
            select(ExperimentJob.job_id, ExperimentJob.variant)
            .where(ExperimentJob.job_id.in_([j for j, _ in jobs]))
            .order_by(ExperimentJob.id)).all():
        variants[job_id] = variants[job_id] or variant
    for job_id, prompts in jobs:
        add(variants[job_id] or LASST_METHOD, "lasst", prompts, job_id)
    for result_id, method, prompts in session.execute(
            select(MethodResult.id, MethodResult.method, MethodResult.prompts)
            .where(MethodResult.scene_id == scene_id)
            .order_by(MethodResult.created_at, MethodResult.id)).all():
        add(method, "uploaded", prompts, result_id)
    return sorted(found.values(), key=lambda m: (m.kind != "lasst", m.method))
