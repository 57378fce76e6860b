"""An experiment: runs (a scene with a prompt set) x variants x seeds, every other setting shared.

`ExperimentSpec` is the typed, frozen, validated description; `plan`/`expand` turn it into the
jobs to run, each with its full `StylizeSettings` and a content key, and say which jobs were
skipped and why. Nothing here touches files or the network, so the command line and the service
expand an experiment identically.

Variant semantics: the first variant is the base; every variant's settings are applied on top of
the shared options and the base's settings, so a variant names only what it changes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, get_type_hints

from ..categories import resolve_category
from ..settings import StylizeSettings, coerce_setting

DEFAULT_MAX_JOBS = 500
DATASETS = ("scannet", "scenenn", "other")
# Fields that are an axis of the experiment itself, never a variant's or an option's.
_AXES = ("seed", "iterations")

_FIELDS = {f.name: f for f in dataclasses.fields(StylizeSettings)}
_HINTS = get_type_hints(StylizeSettings)


@dataclass(frozen=True)
class SceneRef:
    """What an experiment needs to know about a scene.

    id: the scene's identity in content keys (a service scene id, or a digest of local files);
    categories / predicted_categories: NYU40 ids present in the ground-truth / predicted labels,
    or None when the caller did not look (then prompts are not checked against the scene).
    """

    id: str
    dataset: str = "other"
    name: str = ""
    has_predicted_labels: bool = False
    categories: frozenset[int] | None = None
    predicted_categories: frozenset[int] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise ValueError(f"a scene needs a non-empty id; got {self.id!r}")
        if self.dataset not in DATASETS:
            raise ValueError(f"scene '{self.label}': dataset must be one of "
                             f"{', '.join(DATASETS)}; got {self.dataset!r}")
        if self.predicted_categories is not None and not self.has_predicted_labels:
            raise ValueError(f"scene '{self.label}' lists predicted categories but has no "
                             f"predicted labels")

    @property
    def label(self) -> str:
        return self.name or self.id


@dataclass(frozen=True)
class RunSpec:
    """One scene with one prompt set: `prompts` is ((category, text), ...) in styling order."""

    scene: SceneRef
    prompts: tuple[tuple[str, str], ...]

    def __post_init__(self) -> None:
        if not self.prompts:
            raise ValueError(f"run on scene '{self.scene.label}' has no prompt")
        seen: dict[int, str] = {}
        for key, text in self.prompts:
            try:
                cat = resolve_category(key)
            except ValueError as exc:
                raise ValueError(f"run on scene '{self.scene.label}': {exc}") from None
            if cat.id == 0:
                raise ValueError(f"run on scene '{self.scene.label}': category 'unlabelled' "
                                 f"cannot be given a prompt")
            if cat.id in seen:
                raise ValueError(f"run on scene '{self.scene.label}' names category "
                                 f"'{cat.name}' twice ('{seen[cat.id]}' and '{key}')")
            seen[cat.id] = key
            if not isinstance(text, str) or not text.strip():
                raise ValueError(f"run on scene '{self.scene.label}': the prompt for "
                                 f"'{cat.name}' is empty")
            if self.scene.categories is not None and cat.id not in self.scene.categories:
                raise ValueError(f"run on scene '{self.scene.label}': category '{cat.name}' "
                                 f"({cat.id}) is not in the scene")

    @property
    def prompt_dict(self) -> dict[str, str]:
        return dict(self.prompts)

    def category_ids(self) -> list[int]:
        return [resolve_category(k).id for k, _ in self.prompts]


def _setting_value(name: str, value: Any, where: str) -> Any:
    """`value` coerced to setting `name`'s type, with its choices checked (from StylizeSettings)."""
    if name not in _FIELDS:
        raise ValueError(f"{where}: unknown setting '{name}'; the ablation keys are "
                         f"{', '.join(k for k, f in _FIELDS.items() if 'choices' in f.metadata)}"
                         f" and any other field of lasst.settings.StylizeSettings is accepted")
    if name in _AXES:
        field_name = "seeds" if name == "seed" else "iterations"
        raise ValueError(f"{where}: '{name}' cannot be set here; it is the experiment's own "
                         f"'{field_name}' field")
    try:
        coerced = coerce_setting(name, _HINTS[name], value)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    choices = _FIELDS[name].metadata.get("choices")
    if choices is not None and coerced not in choices:
        raise ValueError(f"{where}: {name} must be one of {', '.join(choices)}; got {value!r}")
    return coerced


def _frozen_settings(data: Mapping[str, Any] | Iterable[tuple[str, Any]], where: str
                     ) -> tuple[tuple[str, Any], ...]:
    items = data.items() if isinstance(data, Mapping) else data
    out = []
    for name, value in items:
        out.append((name, _setting_value(name, value, where)))
    return tuple(out)


@dataclass(frozen=True)
class Variant:
    """A named set of setting changes; `settings` is ((name, value), ...), typed."""

    name: str
    settings: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"a variant needs a non-empty name; got {self.name!r}")
        object.__setattr__(self, "settings",
                           _frozen_settings(self.settings, f"variant '{self.name}'"))

    @property
    def changes(self) -> dict[str, Any]:
        return dict(self.settings)


#: The paper's matrix: the base and one variant per ablation of Tables 1 and 2.
PAPER_VARIANTS: tuple[Variant, ...] = (
    Variant("base", (("sampling", "lasst"), ("mask", "gt"), ("regularization", "hsv"))),
    Variant("sampling=text2mesh", (("sampling", "text2mesh"),)),
    Variant("mask=none", (("mask", "none"),)),
    Variant("mask=predicted", (("mask", "predicted"),)),
    Variant("regularization=rgb", (("regularization", "rgb"),)),
    Variant("regularization=none", (("regularization", "none"),)),
)


@dataclass(frozen=True)
class ExperimentSpec:
    """runs x variants x seeds; `iterations` None means lasst's default; `options` are shared
    settings ((name, value), ...) applied under every variant."""

    name: str
    runs: tuple[RunSpec, ...]
    variants: tuple[Variant, ...] = PAPER_VARIANTS
    seeds: tuple[int, ...] = (0,)
    iterations: int | None = None
    options: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"the experiment needs a non-empty name; got {self.name!r}")
        object.__setattr__(self, "runs", tuple(self.runs))
        object.__setattr__(self, "variants", tuple(self.variants))
        if not self.runs:
            raise ValueError("the experiment has no run; give at least one scene with prompts")
        if not self.variants:
            raise ValueError("the experiment has no variant; leave variants out for the "
                             "paper's matrix")
        seeds = tuple(self.seeds)
        if not seeds:
            raise ValueError("the experiment has no seed; leave seeds out for [0]")
        for s in seeds:
            if isinstance(s, bool) or not isinstance(s, int) or s < 0:
                raise ValueError(f"seeds must be non-negative integers; got {s!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must not repeat; got {list(seeds)}")
        object.__setattr__(self, "seeds", seeds)
        if self.iterations is not None and (isinstance(self.iterations, bool)
                                            or not isinstance(self.iterations, int)
                                            or self.iterations < 1):
            raise ValueError(f"iterations must be a positive integer; got {self.iterations!r}")
        object.__setattr__(self, "options", _frozen_settings(self.options, "options"))
        names = [v.name for v in self.variants]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"variant names must be unique; '{dup[0]}' is given more than once")
        # Every variant must build valid settings, and no two may be the same settings.
        seen: dict[tuple, str] = {}
        for v in self.variants:
            s = self.settings_for(v, self.seeds[0])
            key = tuple(sorted((k, repr(x)) for k, x in s.to_dict().items()))
            if key in seen:
                raise ValueError(f"variants '{seen[key]}' and '{v.name}' have the same settings")
            seen[key] = v.name

    @property
    def base(self) -> Variant:
        return self.variants[0]

    def settings_for(self, variant: Variant, seed: int) -> StylizeSettings:
        """Full settings of `variant` at `seed`: options, then the base, then the variant."""
        data: dict[str, Any] = dict(self.options)
        data.update(self.base.changes)
        data.update(variant.changes)
        data["seed"] = seed
        if self.iterations is not None:
            data["iterations"] = self.iterations
        try:
            return StylizeSettings(**data)
        except ValueError as exc:
            raise ValueError(f"variant '{variant.name}': {exc}") from None

    # -- the request body's shape ---------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], scenes: Mapping[str, SceneRef]
                  ) -> "ExperimentSpec":
        """From the service's request body (`name`, `runs: [{scene_id, prompts}]`, `variants`:
        {name: {setting: value}} in order, base first, `seeds`, `iterations`, `options`);
        `scenes` maps each scene id to what is known about it."""
        if not isinstance(data, Mapping):
            raise ValueError(f"an experiment must be an object; got {type(data).__name__}")
        known = {"name", "runs", "variants", "seeds", "iterations", "options"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown experiment field(s): {', '.join(unknown)}; expected "
                             f"{', '.join(sorted(known))}")
        runs = []
        raw_runs = data.get("runs") or []
        if not isinstance(raw_runs, Sequence) or isinstance(raw_runs, str):
            raise ValueError(f"runs must be a list of {{scene_id, prompts}}; got {raw_runs!r}")
        for i, r in enumerate(raw_runs):
            if not isinstance(r, Mapping) or set(r) - {"scene_id", "prompts"}:
                raise ValueError(f"run {i} must be an object with scene_id and prompts; got {r!r}")
            sid = r.get("scene_id")
            if sid not in scenes:
                raise ValueError(f"run {i}: unknown scene {sid!r}")
            prompts = r.get("prompts")
            if not isinstance(prompts, Mapping):
                raise ValueError(f"run {i}: prompts must be an object of category: text; got "
                                 f"{prompts!r}")
            runs.append(RunSpec(scenes[sid], tuple((str(k), v) for k, v in prompts.items())))
        variants = PAPER_VARIANTS
        if data.get("variants") is not None:
            raw = data["variants"]
            if not isinstance(raw, Mapping):
                raise ValueError(f"variants must be an object of name: {{setting: value}}; got "
                                 f"{raw!r}")
            variants = []
            for name, changes in raw.items():
                if not isinstance(changes, Mapping):
                    raise ValueError(f"variant '{name}' must be an object of setting: value; "
                                     f"got {changes!r}")
                variants.append(Variant(str(name), tuple(changes.items())))
        seeds = data.get("seeds", [0])
        if not isinstance(seeds, Sequence) or isinstance(seeds, str):
            raise ValueError(f"seeds must be a list of integers; got {seeds!r}")
        options = data.get("options") or {}
        if not isinstance(options, Mapping):
            raise ValueError(f"options must be an object of setting: value; got {options!r}")
        return cls(name=data.get("name", ""), runs=tuple(runs), variants=tuple(variants),
                   seeds=tuple(seeds), iterations=data.get("iterations"),
                   options=tuple(options.items()))

    def to_dict(self) -> dict[str, Any]:
        """The request body (`from_dict`'s shape; scene ids as `scene_id`)."""
        def plain(v: Any) -> Any:
            return list(v) if isinstance(v, tuple) else v
        return {
            "name": self.name,
            "runs": [{"scene_id": r.scene.id, "prompts": r.prompt_dict} for r in self.runs],
            "variants": {v.name: {k: plain(x) for k, x in v.settings} for v in self.variants},
            "seeds": list(self.seeds),
            "iterations": self.iterations,
            "options": {k: plain(x) for k, x in self.options},
        }


def content_key(scene_id: str, prompts: Sequence[tuple[str, str]],
                settings: StylizeSettings) -> str:
    """sha256 of the scene's identity, the prompts (as NYU40 ids, in order) and every setting:
    two jobs with equal keys compute the same thing, so a finished one can be reused."""
    body = {
        "scene": scene_id,
        "prompts": [[resolve_category(k).id, t.strip()] for k, t in prompts],
        "settings": settings.to_dict(),
    }
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class PlannedJob:
    """One job of an experiment: run index, variant (name and position), seed and its full
    settings."""

    run: int
    variant: str
    variant_index: int
    seed: int
    scene: SceneRef
    prompts: tuple[tuple[str, str], ...]
    settings: StylizeSettings
    content_key: str

    @property
    def settings_dict(self) -> dict[str, Any]:
        return self.settings.to_dict()

    def to_dict(self) -> dict[str, Any]:
        return {"run": self.run, "variant": self.variant, "variant_index": self.variant_index,
                "seed": self.seed, "scene_id": self.scene.id, "scene": self.scene.label,
                "dataset": self.scene.dataset, "prompts": dict(self.prompts),
                "settings": self.settings_dict, "content_key": self.content_key}


@dataclass(frozen=True)
class SkippedJobs:
    """A variant left out on one run (for every seed), and why."""

    run: int
    variant: str
    scene: str
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ExperimentPlan:
    jobs: tuple[PlannedJob, ...]
    skipped: tuple[SkippedJobs, ...]


def _skip_reason(spec: ExperimentSpec, run: RunSpec, settings: StylizeSettings) -> str | None:
    if settings.mask != "predicted":
        return None
    if not run.scene.has_predicted_labels:
        return f"scene '{run.scene.label}' has no predicted labels"
    have = run.scene.predicted_categories
    if have is not None:
        missing = [resolve_category(k).name for k, _ in run.prompts
                   if resolve_category(k).id not in have]
        if missing:
            return (f"the predicted labels of scene '{run.scene.label}' have no "
                    f"{', '.join(repr(m) for m in missing)}")
    return None


def plan(spec: ExperimentSpec, max_jobs: int = DEFAULT_MAX_JOBS) -> ExperimentPlan:
    """Every job (run-major, then variant, then seed) and every skipped run x variant."""
    jobs: list[PlannedJob] = []
    skipped: list[SkippedJobs] = []
    for r, run in enumerate(spec.runs):
        for vi, variant in enumerate(spec.variants):
            first = spec.settings_for(variant, spec.seeds[0])
            reason = _skip_reason(spec, run, first)
            if reason is not None:
                skipped.append(SkippedJobs(r, variant.name, run.scene.label, reason))
                continue
            for seed in spec.seeds:
                settings = spec.settings_for(variant, seed)
                jobs.append(PlannedJob(r, variant.name, vi, seed, run.scene, run.prompts,
                                       settings, content_key(run.scene.id, run.prompts,
                                                             settings)))
    if not jobs:
        why = f" ({skipped[0].reason})" if skipped else ""
        raise ValueError(f"the experiment expands to no job{why}")
    if len(jobs) > max_jobs:
        raise ValueError(f"the experiment expands to {len(jobs)} jobs, more than the maximum of "
                         f"{max_jobs}")
    return ExperimentPlan(tuple(jobs), tuple(skipped))


def expand(spec: ExperimentSpec, max_jobs: int = DEFAULT_MAX_JOBS) -> list[PlannedJob]:
    """The jobs of `spec` (see `plan` for the skipped ones)."""
    return list(plan(spec, max_jobs).jobs)


@dataclass(frozen=True)
class ComparisonPair:
    """A study pair: the base job (A) and a variant's job (B) of the same run and seed."""

    comparison: str
    run: int
    seed: int
    a: PlannedJob
    b: PlannedJob


def comparison_pairs(jobs: Iterable[PlannedJob]) -> list[ComparisonPair]:
    """Each non-base variant's job paired with the base job of its run and seed (the base is
    variant index 0), named "BASE vs VARIANT"; one pair per (variant, run, seed), so building
    the pairs again from the same jobs gives the same list."""
    jobs = list(jobs)
    base = {(j.run, j.seed): j for j in jobs if j.variant_index == 0}
    pairs = []
    for j in sorted(jobs, key=lambda j: (j.variant_index, j.run, j.seed)):
        a = base.get((j.run, j.seed))
        if j.variant_index == 0 or a is None:
            continue
        pairs.append(ComparisonPair(f"{a.variant} vs {j.variant}", j.run, j.seed, a, j))
    return pairs
