"""Three synthetic rooms for experiment tests and the TOML naming them: two in the ScanNet
layout (one with predicted labels that miss the sofa), one in SceneNN's; the default matrix, two
seeds, one iteration, tiny renders (the bookkeeping is under test, not the styling)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lasst.testing.synthetic import make_room, write_scannet_pair, write_scenenn

# ratio_max: with mask=none the whole room is the target, and in these small rooms it fills most
# of every candidate view
OPTIONS = {"ratio_max": 0.95, "image_size": 32, "n_views": 2, "n_augs": 1, "max_views": 6, "min_views": 2,
           "score_views": 2, "search_candidates": 30, "search_image_size": 24,
           "fourier_features": 8, "mlp_width": 16, "mlp_depth": 1, "render_ahead": False}

RUN_PROMPTS = {"a": {"floor": "wooden floor", "table": "steel table"},
               "b": {"floor": "marble floor"},
               "c": {"wall": "brick wall"}}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


def write_rooms(d: Path) -> dict[str, dict[str, Path | str]]:
    """The files of rooms a, b (ScanNet) and c (SceneNN) under ``d``: {name: {role: path}}."""
    a, b, c = (make_room(seed=s, target_vertices=700) for s in (11, 12, 13))
    a_mesh, a_labels = write_scannet_pair(a, d / "a", "scene0011_00")
    b_mesh, b_labels = write_scannet_pair(b, d / "b", "scene0012_00")
    c_mesh, c_labels = write_scenenn(c, d / "c", "013")
    predicted = a.labels.copy()
    predicted[predicted == 6] = 1            # a segmentation that misses the sofa
    np.savetxt(d / "a" / "predicted.txt", predicted, fmt="%d")
    return {"a": {"dataset": "scannet", "mesh": a_mesh, "labels": a_labels,
                  "predicted_labels": d / "a" / "predicted.txt"},
            "b": {"dataset": "scannet", "mesh": b_mesh, "labels": b_labels},
            "c": {"dataset": "scenenn", "mesh": c_mesh, "labels": c_labels}}


def write_experiment(d: Path, clip_dir: Path | str, seeds=(0, 1), iterations: int = 1) -> Path:
    """``d/experiment.toml`` over ``write_rooms(d)``; returns its path."""
    rooms = write_rooms(d)
    lines = ['name = "three rooms"', f"seeds = {list(seeds)}", f"iterations = {iterations}",
             f'clip = "{clip_dir}"', "", "[options]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in OPTIONS.items()]
    for name, files in rooms.items():
        lines += ["", f"[scenes.{name}]", f'dataset = "{files["dataset"]}"']
        lines += [f'{role} = "{Path(p).relative_to(d)}"' for role, p in files.items()
                  if role != "dataset"]
    for name, prompts in RUN_PROMPTS.items():
        inner = ", ".join(f'{k} = "{v}"' for k, v in prompts.items())
        lines += ["", "[[runs]]", f'scene = "{name}"', f"prompts = {{ {inner} }}"]
    path = d / "experiment.toml"
    path.write_text("\n".join(lines) + "\n")
    return path
