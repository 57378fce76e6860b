"""The typed report of a run, written as `report.json` beside the stylised mesh.

`RunReport.to_json()` gives the JSON-able dict that is written; `RunReport.from_json()` reads
one back (a dict or the file's text) and checks it. Readers ignore keys they do not know, so
a report written by a newer lasst still reads; a missing or mistyped known field raises
`ValueError`.
"""

from __future__ import annotations

import dataclasses
import json
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union, get_args, get_origin, get_type_hints

from .atomic import write_json
from .settings import StylizeSettings

REPORT_FILE = "report.json"


def _convert(value: Any, hint: Any, where: str) -> Any:
    """`value` read from JSON as the type `hint` (dataclasses, tuples, dicts, scalars)."""
    origin = get_origin(hint)
    if origin in (Union, types.UnionType):
        args = get_args(hint)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], where)
    if hint is StylizeSettings:
        if not isinstance(value, Mapping):
            raise ValueError(f"report field {where} must be an object; got {value!r}")
        return StylizeSettings.from_dict(dict(value))
    if dataclasses.is_dataclass(hint):
        return _from_mapping(hint, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"report field {where} must be a list; got {value!r}")
        args = get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ValueError(f"report field {where} must have {len(args)} items; got {value!r}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(args, value)))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ValueError(f"report field {where} must be an object; got {value!r}")
        _, vt = get_args(hint)
        return {str(k): _convert(v, vt, f"{where}.{k}") for k, v in value.items()}
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"report field {where} must be a number; got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"report field {where} must be an integer; got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"report field {where} must be text; got {value!r}")
        return value
    return value


def _from_mapping(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ValueError(f"report field {where} must be an object; got {type(data).__name__}")
    hints = get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ValueError(f"report field {where}.{f.name} is missing")
            continue
        kwargs[f.name] = _convert(data[f.name], hints[f.name], f"{where}.{f.name}")
    return cls(**kwargs)


def _to_jsonable(value: Any) -> Any:
    if isinstance(value, StylizeSettings):
        return value.to_dict()
    if dataclasses.is_dataclass(value):
        return {f.name: _to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_to_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _to_jsonable(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class KeptView:
    """One view the search kept: elevation from +z and azimuth around z (radians), the field
    of view it was measured with (radians) and the category's pixel fraction in it."""

    elevation: float
    azimuth: float
    fov: float
    ratio: float


@dataclass(frozen=True)
class CategoryReport:
    """What one optimisation did (one category, or the whole room with mask=none: name
    "room", id 0). Times in seconds.

    view search (LASST sampling; zeros and empty with Text2Mesh sampling): `views_found`
    views kept of `view_candidates` candidates drawn in `search_attempts` attempts;
    `ratio_bounds` the pixel-fraction bounds in force at the end (the configured ones unless
    an attempt failed); `views` every kept view.
    scores: `clip_score_eval` on evaluation views that depend only on the scene, the category
    and the seed (mean over `scored_categories`, each with its own prompt);
    `clip_score_before` the same on the input colours; `clip_score_train` the released
    definition, the negated semantic loss on the augmented training views averaged over the
    last 10 iterations; `clip_score` = `clip_score_eval`.
    """

    name: str
    id: int
    prompt: str
    vertices: int
    views_found: int
    view_candidates: int
    ratio_bounds: tuple[float, ...]
    iterations: int
    preprocess_seconds: float
    optimize_seconds: float
    final_losses: dict[str, float]
    clip_score: float
    clip_score_before: float
    search_attempts: int = 0
    clip_score_eval: float | None = None
    clip_score_train: float | None = None
    views: tuple[KeptView, ...] = ()
    scored_categories: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return _to_jsonable(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "CategoryReport":
        return _from_mapping(cls, data, "category")


@dataclass(frozen=True)
class SkippedCategory:
    """A category left unstyled (too_few_views="skip"): its view search kept `views_found`
    views, fewer than `min_views`, of `view_candidates` candidates in `search_attempts`
    attempts, with `ratio_bounds` the bounds in force at the end; `reason` says it in a
    sentence. Its vertices keep their input colours."""

    name: str
    id: int
    prompt: str
    vertices: int
    views_found: int
    min_views: int
    view_candidates: int
    search_attempts: int
    ratio_bounds: tuple[float, ...]
    reason: str

    def to_json(self) -> dict[str, Any]:
        return _to_jsonable(self)


@dataclass(frozen=True)
class RunReport:
    """One run: its categories in the order they were styled (and those it skipped), the
    settings used, the model and where it ran, the scene's size and where it came from, warnings and package versions."""

    categories: tuple[CategoryReport, ...]
    settings: StylizeSettings
    model_id: str
    seed: int
    precision: str
    mlp_precision: str
    device: str
    vertices: int
    faces: int
    source: str
    warnings: tuple[str, ...] = ()
    versions: dict[str, str] = field(default_factory=dict)
    # How the labels were made when `lasst label` predicted them (its sidecar); None for a
    # scan's own labels.
    labels_predicted: dict[str, Any] | None = None
    # categories the run left unstyled, in the order they came (too_few_views="skip")
    skipped: tuple[SkippedCategory, ...] = ()

    @property
    def clip_score(self) -> float | None:
        """Mean CLIP score over the categories (None for a run without categories)."""
        scores = [c.clip_score for c in self.categories]
        return sum(scores) / len(scores) if scores else None

    def to_json(self) -> dict[str, Any]:
        """The JSON-able dict written as report.json."""
        return _to_jsonable(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any] | str | bytes) -> "RunReport":
        """Read a report from its dict or JSON text; ValueError when it is not one."""
        if isinstance(data, (str, bytes)):
            try:
                data = json.loads(data)
            except json.JSONDecodeError as exc:
                raise ValueError(f"report is not valid JSON: {exc}") from None
        return _from_mapping(cls, data, "report")

    def write(self, path: str | Path) -> None:
        """Write as JSON to `path`, all or nothing."""
        write_json(path, self.to_json())

    @classmethod
    def read(cls, path: str | Path) -> "RunReport":
        try:
            text = Path(path).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ValueError(f"report not found: {path}") from None
        return cls.from_json(text)
