import numpy as np
import pytest

from lasst.prompts import PromptError, PromptSpec, resolve_prompts

# wall 1, floor 2, refrigerator 24; sofa 6 is listed with no vertices (absent)
PRESENT = {1: 500, 2: 300, 24: 40, 6: 0}


def test_resolves_names_aliases_and_ids_in_order(tmp_path):
    from PIL import Image

    image = tmp_path / "marble.png"
    Image.fromarray(np.full((8, 8, 3), 200, np.uint8)).save(image)
    specs = resolve_prompts({"fridge": " steel ", "2": "wooden floor", "Wall": f"image:{image}"},
                            PRESENT)
    assert [s.category.name for s in specs] == ["refrigerator", "floor", "wall"]
    assert specs[0] == PromptSpec(specs[0].category, text="steel")
    assert specs[2].image == image and specs[2].text is None
    assert specs[2].label == f"image:{image}"


@pytest.mark.parametrize("prompts, message", [
    ({}, "no prompt given"),
    ({"spaceship": "x"}, "unknown category 'spaceship'"),
    ({"unlabelled": "x"}, "category 'unlabelled' (0) cannot be given a prompt"),
    ({"toilet": "golden"}, "category 'toilet' (33) is not in this scene; present: wall (1): 500 "
                           "vertices, floor (2): 300 vertices, refrigerator (24): 40 vertices"),
    ({"sofa": "leather"}, "category 'sofa' (6) is not in this scene"),
    ({"fridge": "steel", "24": "chrome"}, "category 'refrigerator' is given more than one "
                                          "prompt ('fridge' and '24')"),
    ({"floor": "   "}, "the prompt for 'floor' is empty"),
    ({"floor": 3}, "the prompt for 'floor' must be text; got int"),
    ({"floor": "image:"}, "the style image reference for 'floor' names no file"),
    ({"floor": "image:/no/such.png"}, "style image for 'floor' not found: /no/such.png"),
])
def test_one_message_per_case(prompts, message):
    with pytest.raises(PromptError) as info:
        resolve_prompts(prompts, PRESENT)
    assert str(info.value).startswith(message)
    assert isinstance(info.value, ValueError)


def test_empty_scene_says_so():
    with pytest.raises(PromptError, match=r"present: none \(every vertex is unlabelled\)"):
        resolve_prompts({"floor": "x"}, {})
