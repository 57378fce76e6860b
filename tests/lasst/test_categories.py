import numpy as np
import pytest

from lasst.categories import (
    ALIASES,
    NYU40,
    NYU40_NAMES,
    Category,
    category_name,
    nyu_class_to_id,
    resolve_category,
)

METHOD_MD_NAMES = (
    "unlabelled wall floor cabinet bed chair sofa table door window bookshelf picture counter "
    "blinds desk shelves curtain dresser pillow mirror|floor mat|clothes ceiling books "
    "refrigerator television paper towel|shower curtain|box whiteboard person nightstand toilet "
    "sink lamp bathtub bag|other structure|other furniture|other prop"
)


def _expected_names():
    out = []
    for chunk in METHOD_MD_NAMES.split("|"):
        if chunk.startswith("floor mat") or chunk.startswith("shower curtain") or chunk.startswith("other"):
            out.append(chunk.strip())
        else:
            out.extend(chunk.split())
    return out


def test_table_matches_method_md():
    assert len(NYU40) == 41
    assert list(NYU40_NAMES) == _expected_names()
    for i, cat in enumerate(NYU40):
        assert cat == Category(i, NYU40_NAMES[i])
    assert NYU40[24].name == "refrigerator"
    assert NYU40[20].name == "floor mat"


def test_category_is_frozen():
    with pytest.raises(AttributeError):
        NYU40[1].id = 3  # type: ignore[misc]


@pytest.mark.parametrize("cat", NYU40)
def test_every_name_and_id_resolves(cat):
    assert resolve_category(cat.name) == cat
    assert resolve_category(cat.name.upper()) == cat
    assert resolve_category(cat.id) == cat
    assert resolve_category(str(cat.id)) == cat
    assert resolve_category(f" {cat.id} ") == cat


@pytest.mark.parametrize(
    "alias, expected",
    [
        ("fridge", "refrigerator"),
        ("Fridge", "refrigerator"),
        ("rug", "floor mat"),
        ("carpet", "floor mat"),
        ("couch", "sofa"),
        ("tv", "television"),
        ("TV", "television"),
        ("bookcase", "bookshelf"),
        ("book shelf", "bookshelf"),
        ("cupboard", "cabinet"),
        ("night stand", "nightstand"),
        ("night-stand", "nightstand"),
        ("Night_Stand", "nightstand"),
        ("bedside table", "nightstand"),
        ("floor_mat", "floor mat"),
        ("floormat", "floor mat"),
        ("otherprop", "other prop"),
        ("otherfurniture", "other furniture"),
        ("otherstructure", "other structure"),
        ("white board", "whiteboard"),
        ("bath tub", "bathtub"),
        ("shelf", "shelves"),
        ("painting", "picture"),
        ("unlabeled", "unlabelled"),
        ("  WALL  ", "wall"),
    ],
)
def test_aliases(alias, expected):
    assert resolve_category(alias).name == expected


def test_all_aliases_point_to_real_names():
    assert len(ALIASES) >= 40
    for alias, target in ALIASES.items():
        assert target in NYU40_NAMES, alias
        assert resolve_category(alias).name == target


def test_numpy_integer_ids():
    assert resolve_category(np.int64(24)).name == "refrigerator"
    assert resolve_category(np.uint8(2)).name == "floor"


@pytest.mark.parametrize("bad", [41, -1, "41", "-3", "999"])
def test_bad_ids(bad):
    with pytest.raises(ValueError, match="between 0 and 40") as info:
        resolve_category(bad)
    assert str(bad) in str(info.value)


def test_unknown_name_suggests_close_names():
    with pytest.raises(ValueError) as info:
        resolve_category("fridg")
    msg = str(info.value)
    assert "'fridg'" in msg and "refrigerator" in msg
    with pytest.raises(ValueError, match="sofa"):
        resolve_category("sofaa")


def test_unknown_name_without_close_match():
    with pytest.raises(ValueError) as info:
        resolve_category("xyzzy")
    assert "xyzzy" in str(info.value) and "0-40" in str(info.value)


@pytest.mark.parametrize("bad", ["", "   ", 3.5, None, True, ["floor"]])
def test_bad_types_and_empty(bad):
    with pytest.raises(ValueError):
        resolve_category(bad)  # type: ignore[arg-type]


def test_category_name_and_str():
    assert category_name(6) == "sofa"
    assert str(NYU40[24]) == "refrigerator (24)"


@pytest.mark.parametrize(
    "text, expected",
    [("chair", 5), ("otherprop", 40), ("", 0), (None, 0), ("unknown", 0), ("Floor Mat", 20), ("tv", 25)],
)
def test_nyu_class_to_id(text, expected):
    assert nyu_class_to_id(text) == expected


def test_nyu_class_to_id_rejects_nonsense():
    with pytest.raises(ValueError, match="spaceship"):
        nyu_class_to_id("spaceship")
