"""The new-experiment form of the web app: what it offers for a scene (a prompt per category on
the scene, the paper's variants with the base named), the ``POST /experiments`` body its fields
ask for, and the values to show again when the experiment is refused.

The body goes to ``server.experiments.service.create_experiment``, the function
``POST /experiments`` calls, so the form refuses exactly what the API refuses.
"""
from __future__ import annotations

from typing import Any

from lasst.experiments.spec import PAPER_VARIANTS

from server.core.schemas import SceneStored
from server.webapp import presenters

#: The prompt field of a category: ``prompt:<NYU40 name>``.
PROMPT_PREFIX = "prompt:"
BASE = PAPER_VARIANTS[0]
MAX_SEEDS = 20


def settings_text(changes: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in changes.items())


def variant_choices(scene: SceneStored | None) -> list[dict[str, Any]]:
    """The paper's variants after the base, each ``{name, available, why}``; ``mask=predicted``
    only where the scene has predicted labels."""
    has_predicted = scene is not None and scene.predicted_labels_path is not None
    out = []
    for v in PAPER_VARIANTS[1:]:
        available = has_predicted or dict(v.settings).get("mask") != "predicted"
        out.append({"name": v.name, "available": available,
                    "why": "" if available else "no predicted labels on this scene"})
    return out


def blank_form(scene: SceneStored | None) -> dict[str, Any]:
    return {"name": f"{scene.name} ablation" if scene else "", "prompts": {},
            "variants": [v["name"] for v in variant_choices(scene) if v["available"]],
            "seeds": "0", "iterations": str(presenters.default_iterations()), "options": ""}


def shown_form(form) -> dict[str, Any]:
    """The submitted values, to fill the form again."""
    def text(name: str) -> str:
        v = form.get(name)
        return v if isinstance(v, str) else ""

    prompts = {k.removeprefix(PROMPT_PREFIX): v for k, v in form.multi_items()
               if k.startswith(PROMPT_PREFIX) and isinstance(v, str)}
    return {"name": text("name"), "scene_id": text("scene_id"), "prompts": prompts,
            "variants": [v for v in form.getlist("variant") if isinstance(v, str)],
            "seeds": text("seeds"), "iterations": text("iterations"), "options": text("options")}


def _seeds(text: str) -> list[int]:
    parts = [p.strip() for p in text.replace(",", " ").split()]
    if not parts:
        raise ValueError("give at least one seed, e.g. 0 or 0, 1, 2")
    seeds = []
    for p in parts:
        if not p.isdigit():
            raise ValueError(f"seeds must be whole numbers separated by commas; got {p!r}")
        seeds.append(int(p))
    if len(seeds) > MAX_SEEDS:
        raise ValueError(f"give at most {MAX_SEEDS} seeds; got {len(seeds)}")
    return seeds


def experiment_body(shown: dict[str, Any], scene: SceneStored) -> dict[str, Any]:
    """The ``POST /experiments`` body of the form (one run: the chosen scene); ValueError with
    one sentence."""
    name = shown["name"].strip()
    if not name:
        raise ValueError("give the experiment a name")
    present = {c.name for c in scene.categories}
    prompts = {}
    for cat, text in shown["prompts"].items():
        if not text.strip():
            continue
        if cat not in present:
            raise ValueError(f"scene '{scene.name}' has no category {cat!r}")
        prompts[cat] = text.strip()
    if not prompts:
        raise ValueError("write a prompt for at least one category")
    known = {v["name"]: v for v in variant_choices(scene)}
    variants: dict[str, dict[str, Any]] = {BASE.name: BASE.changes}
    for chosen in shown["variants"]:
        v = known.get(chosen)
        if v is None:
            raise ValueError(f"unknown variant {chosen!r}; choose among {', '.join(known)}")
        if not v["available"]:
            raise ValueError(f"variant {chosen} cannot run here: {v['why']}")
    # the paper's order, whatever order the fields came in
    for v in PAPER_VARIANTS[1:]:
        if v.name in shown["variants"]:
            variants[v.name] = v.changes
    body: dict[str, Any] = {"name": name, "runs": [{"scene_id": scene.id, "prompts": prompts}],
                            "variants": variants, "seeds": _seeds(shown["seeds"]),
                            "options": presenters.parse_options(shown["options"])}
    iterations = shown["iterations"].strip()
    if iterations:
        if not iterations.isdigit():
            raise ValueError(f"iterations must be a whole number; got {iterations!r}")
        body["iterations"] = int(iterations)
    return body
