"""Prompts of a run: `{category: prompt}` resolved against the categories a scene holds.

`resolve_prompts` is the one place a prompt is validated (the command line, the API and the
worker all call it), so every bad input gets the same one-sentence message.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from .categories import Category, resolve_category

IMAGE_PREFIX = "image:"


class PromptError(ValueError):
    """A prompt that cannot be used; the message is one sentence meant for the user."""


@dataclass(frozen=True)
class PromptSpec:
    """One category to restyle: a text prompt or a style image."""

    category: Category
    text: str | None = None
    image: Path | None = None

    @property
    def label(self) -> str:
        """The prompt as the user wrote it (`image:PATH` for a style image)."""
        return self.text if self.text is not None else f"{IMAGE_PREFIX}{self.image}"


def _present_listing(present: Mapping[int, int]) -> str:
    items = sorted(present.items(), key=lambda kv: (-kv[1], kv[0]))
    listing = ", ".join(f"{resolve_category(i).name} ({i}): {n} vertices" for i, n in items)
    return listing or "none (every vertex is unlabelled)"


def resolve_prompts(prompts: Mapping[str, str], present: Mapping[int, int], *,
                    whole_room: bool = False) -> list[PromptSpec]:
    """Resolve `{category name, alias or id: prompt}` against the scene's categories.

    present: NYU40 id -> vertex count of the scene (`Scene.categories()`); ids with no vertex
    count as absent. whole_room: the run restyles every vertex with the prompts joined
    (mask="none"), so a category need not be in the scene: an unlabelled scan can be styled.
    A prompt `image:PATH` names a style image file. Returns one `PromptSpec` per entry, in the
    order given; raises `PromptError` for: no prompt at all, an unknown
    category, the unlabelled category, a category absent from the scene, two entries naming
    one category, an empty prompt, a style image reference without a path or whose file does
    not exist.
    """
    if not isinstance(prompts, Mapping) or not prompts:
        raise PromptError('no prompt given; use e.g. --prompt floor="wooden floor"')
    have = {int(i): int(n) for i, n in present.items() if int(n) > 0}
    specs: list[PromptSpec] = []
    seen: dict[int, str] = {}
    for key, value in prompts.items():
        try:
            cat = resolve_category(key)
        except ValueError as exc:
            raise PromptError(str(exc)) from None
        if cat.id == 0:
            raise PromptError("category 'unlabelled' (0) cannot be given a prompt")
        if cat.id not in have and not whole_room:
            raise PromptError(f"category '{cat.name}' ({cat.id}) is not in this scene; present: "
                              f"{_present_listing(have)}")
        if cat.id in seen:
            raise PromptError(f"category '{cat.name}' is given more than one prompt "
                              f"({seen[cat.id]!r} and {key!r})")
        seen[cat.id] = str(key)
        if not isinstance(value, str):
            raise PromptError(f"the prompt for '{cat.name}' must be text; got "
                              f"{type(value).__name__}")
        text = value.strip()
        if not text:
            raise PromptError(f"the prompt for '{cat.name}' is empty")
        if text.startswith(IMAGE_PREFIX):
            ref = text[len(IMAGE_PREFIX):].strip()
            if not ref:
                raise PromptError(f"the style image reference for '{cat.name}' names no file; "
                                  f"write image:PATH")
            path = Path(ref).expanduser()
            if not path.is_file():
                raise PromptError(f"style image for '{cat.name}' not found: {path}")
            specs.append(PromptSpec(cat, image=path))
        else:
            specs.append(PromptSpec(cat, text=text))
    return specs
