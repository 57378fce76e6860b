"""NYU40 semantic categories (the label ids of ScanNet and SceneNN) and loose name resolution.

``NYU40`` is a tuple of 41 :class:`Category` objects indexed by id (``NYU40[24].name ==
"refrigerator"``; id 0 is "unlabelled"). :func:`resolve_category` turns what a user typed
("fridge", "Couch", "24", 24) into a :class:`Category`; unknown names raise ``ValueError`` with
close suggestions.
"""

from __future__ import annotations

import difflib
import numbers
import re
from dataclasses import dataclass

__all__ = [
    "Category",
    "NYU40",
    "NYU40_NAMES",
    "ALIASES",
    "UNLABELLED",
    "resolve_category",
    "category_name",
    "nyu_class_to_id",
    "CATEGORY_COLORS",
    "category_color",
]


@dataclass(frozen=True)
class Category:
    """One NYU40 category: ``id`` in 0..40 and its canonical ``name`` (e.g. ``"floor mat"``)."""

    id: int
    name: str

    def __str__(self) -> str:
        return f"{self.name} ({self.id})"


NYU40_NAMES: tuple[str, ...] = (
    "unlabelled",
    "wall",
    "floor",
    "cabinet",
    "bed",
    "chair",
    "sofa",
    "table",
    "door",
    "window",
    "bookshelf",
    "picture",
    "counter",
    "blinds",
    "desk",
    "shelves",
    "curtain",
    "dresser",
    "pillow",
    "mirror",
    "floor mat",
    "clothes",
    "ceiling",
    "books",
    "refrigerator",
    "television",
    "paper",
    "towel",
    "shower curtain",
    "box",
    "whiteboard",
    "person",
    "nightstand",
    "toilet",
    "sink",
    "lamp",
    "bathtub",
    "bag",
    "other structure",
    "other furniture",
    "other prop",
)

NYU40: tuple[Category, ...] = tuple(Category(i, n) for i, n in enumerate(NYU40_NAMES))
UNLABELLED = NYU40[0]

# Loose names users (and datasets) write -> canonical NYU40 name. Keys are in normalised form
# (lower case, single spaces; see _normalise). Spelling variants without spaces/hyphens are
# handled by the space-free comparison in resolve_category, so "night stand", "night-stand" and
# "nightstand" all match without separate entries.
ALIASES: dict[str, str] = {
    # unlabelled
    "unlabeled": "unlabelled",
    "none": "unlabelled",
    "unknown": "unlabelled",
    "void": "unlabelled",
    "background": "unlabelled",
    # wall / floor / ceiling
    "walls": "wall",
    "floors": "floor",
    "ground": "floor",
    "flooring": "floor",
    "roof": "ceiling",
    # furniture
    "cupboard": "cabinet",
    "cupboards": "cabinet",
    "cabinets": "cabinet",
    "kitchen cabinet": "cabinet",
    "wardrobe": "cabinet",
    "closet": "cabinet",
    "beds": "bed",
    "chairs": "chair",
    "armchair": "chair",
    "office chair": "chair",
    "stool": "chair",
    "couch": "sofa",
    "settee": "sofa",
    "sofas": "sofa",
    "tables": "table",
    "coffee table": "table",
    "dining table": "table",
    "doors": "door",
    "windows": "window",
    "bookcase": "bookshelf",
    "book shelf": "bookshelf",
    "bookshelves": "bookshelf",
    "painting": "picture",
    "photo": "picture",
    "poster": "picture",
    "frame": "picture",
    "countertop": "counter",
    "kitchen counter": "counter",
    "blind": "blinds",
    "window blinds": "blinds",
    "desks": "desk",
    "shelf": "shelves",
    "curtains": "curtain",
    "drape": "curtain",
    "drapes": "curtain",
    "chest of drawers": "dresser",
    "pillows": "pillow",
    "cushion": "pillow",
    "cushions": "pillow",
    "mirrors": "mirror",
    "rug": "floor mat",
    "rugs": "floor mat",
    "carpet": "floor mat",
    "mat": "floor mat",
    "doormat": "floor mat",
    "bath mat": "floor mat",
    "clothing": "clothes",
    "book": "books",
    "fridge": "refrigerator",
    "refridgerator": "refrigerator",
    "freezer": "refrigerator",
    "tv": "television",
    "tvs": "television",
    "monitor": "television",
    "screen": "television",
    "papers": "paper",
    "towels": "towel",
    "boxes": "box",
    "carton": "box",
    "white board": "whiteboard",
    "blackboard": "whiteboard",
    "people": "person",
    "human": "person",
    "night stand": "nightstand",
    "bedside table": "nightstand",
    "bedside cabinet": "nightstand",
    "toilets": "toilet",
    "wc": "toilet",
    "sinks": "sink",
    "basin": "sink",
    "lamps": "lamp",
    "light": "lamp",
    "bath": "bathtub",
    "bath tub": "bathtub",
    "tub": "bathtub",
    "bags": "bag",
    "backpack": "bag",
    # the three "other" classes as datasets spell them (SceneNN / ScanNet tsv)
    "otherstructure": "other structure",
    "other struct": "other structure",
    "otherfurniture": "other furniture",
    "other furntr": "other furniture",
    "otherprop": "other prop",
    "other props": "other prop",
    "prop": "other prop",
}


def _normalise(text: str) -> str:
    """Lower case, ``_``/``-`` as spaces, runs of whitespace collapsed, stripped."""
    return re.sub(r"\s+", " ", re.sub(r"[_\-]+", " ", text.strip().lower())).strip()


def _squash(text: str) -> str:
    return text.replace(" ", "")


_BY_NAME: dict[str, Category] = {_normalise(c.name): c for c in NYU40}
for _alias, _target in ALIASES.items():
    _BY_NAME.setdefault(_normalise(_alias), _BY_NAME[_target])
_BY_SQUASHED: dict[str, Category] = {}
for _key, _cat in _BY_NAME.items():
    _BY_SQUASHED.setdefault(_squash(_key), _cat)


def _suggestions(key: str, n: int = 3) -> list[str]:
    """Up to ``n`` close matches for ``key``, formatted ``'refrigerator' (alias 'fridge')``."""
    out: list[str] = []
    seen: set[str] = set()
    for match in difflib.get_close_matches(key, list(_BY_NAME), n=10, cutoff=0.6):
        name = _BY_NAME[match].name
        if name in seen:
            continue
        seen.add(name)
        out.append(f"'{name}'" if match == _normalise(name) else f"'{name}' (alias '{match}')")
        if len(out) >= n:
            break
    return out


def resolve_category(name_or_id: str | int) -> Category:
    """Resolve a category name, alias or id to a :class:`Category`.

    Accepts an ``int`` in 0..40, a numeric string (``"24"``), a NYU40 name in any case
    (``"Floor Mat"``, ``"floor_mat"``, ``"floormat"``) or a common alias (``"fridge"`` ->
    refrigerator, ``"rug"`` -> floor mat, ``"couch"`` -> sofa, ``"tv"`` -> television, ...).

    Raises ``ValueError`` naming the bad input and suggesting close category names.
    """
    if isinstance(name_or_id, bool):
        raise ValueError(f"category must be a NYU40 name or id, got {name_or_id!r}")
    if isinstance(name_or_id, numbers.Integral):
        value = int(name_or_id)
        if 0 <= value < len(NYU40):
            return NYU40[value]
        raise ValueError(f"category id must be between 0 and 40, got {name_or_id!r}")
    if not isinstance(name_or_id, str):
        raise ValueError(
            f"category must be a NYU40 name (str) or id (int), got {type(name_or_id).__name__} "
            f"{name_or_id!r}"
        )
    stripped = name_or_id.strip()
    if re.fullmatch(r"[+-]?\d+", stripped):
        value = int(stripped)
        if 0 <= value < len(NYU40):
            return NYU40[value]
        raise ValueError(f"category id must be between 0 and 40, got {name_or_id!r}")
    key = _normalise(name_or_id)
    if not key:
        raise ValueError(f"category name is empty, got {name_or_id!r}")
    if key in _BY_NAME:
        return _BY_NAME[key]
    squashed = _squash(key)
    if squashed in _BY_SQUASHED:
        return _BY_SQUASHED[squashed]
    hint = _suggestions(key)
    if hint:
        tail = "did you mean " + ", ".join(hint) + "?"
    else:
        tail = "use a NYU40 name such as 'floor', 'wall', 'chair' or an id 0-40."
    raise ValueError(f"unknown category {name_or_id!r}: {tail}")


def category_name(category_id: int) -> str:
    """Canonical NYU40 name of ``category_id`` (0..40); ``ValueError`` otherwise."""
    return resolve_category(int(category_id)).name


def nyu_class_to_id(nyu_class: str | None) -> int:
    """Map a SceneNN ``nyu_class`` string (e.g. ``"otherprop"``, ``"chair"``, ``""``) to a NYU40 id.

    Empty / missing / "unknown" strings map to 0. Raises ``ValueError`` for a name that is not
    a NYU40 category or alias.
    """
    if nyu_class is None or not str(nyu_class).strip():
        return 0
    return resolve_category(str(nyu_class)).id


# Colours of the categories in the service's views (scene page legend, 3D colouring), indexed by
# id; 0 (unlabelled) is the viewers' grey. Chosen by farthest-point sampling in CIELAB under
# CIEDE2000 from an sRGB grid (lightness 30..88, chroma <= 75), away from the viewers'
# background and greys, the categories most often present in scans (ScanNet's benchmark
# classes, then bag, box, pillow, lamp, ...) first: any two of those differ by at least 15
# CIEDE2000 units, any two of all forty by at least 14.
CATEGORY_COLORS: tuple[str, ...] = (
    "#9a9a9a", "#960000", "#1e3cb4", "#005a00", "#00f096", "#d21e87",
    "#ffd23c", "#966900", "#ff694b", "#007878", "#0087ff", "#ff96ff",
    "#78962d", "#c34b00", "#695a5a", "#96003c", "#00f0ff", "#96c3b4",
    "#3c4b4b", "#96d2ff", "#4b4b69", "#006996", "#c35ad2", "#00872d",
    "#8778b4", "#693c0f", "#b49600", "#ffd2a5", "#ffb4b4", "#b47887",
    "#d23c4b", "#697878", "#879678", "#2da5c3", "#00a578", "#b48769",
    "#c3d296", "#c3c3ff", "#69694b", "#ff962d", "#781e78",
)


def category_color(category_id: int) -> str:
    """The display colour of NYU40 id ``category_id`` as ``#rrggbb`` (``ValueError`` outside
    0..40)."""
    if isinstance(category_id, bool) or not 0 <= int(category_id) < len(CATEGORY_COLORS):
        raise ValueError(f"category id must be in 0..40, got {category_id!r}")
    return CATEGORY_COLORS[int(category_id)]
