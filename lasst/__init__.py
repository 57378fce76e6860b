"""lasst: language-guided semantic style transfer of 3D indoor scenes.

The public API (docs/architecture.md, "lasst public API") is importable from here, e.g.
`from lasst import stylize, StylizeSettings, load_scene`. The names are loaded on first use
(`__getattr__`), so `import lasst` itself stays cheap: no torch, no CLIP.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: public name -> the module that defines it
_PUBLIC = {
    "NYU40": "lasst.categories", "resolve_category": "lasst.categories",
    "Scene": "lasst.scene", "SceneError": "lasst.scene", "load_scene": "lasst.scene",
    "load_labels": "lasst.scene", "read_obj": "lasst.scene", "write_obj": "lasst.scene",
    "StylizeSettings": "lasst.settings", "MethodSettings": "lasst.settings",
    "RunSettings": "lasst.settings",
    "load_clip": "lasst.clip", "ModelUnavailableError": "lasst.clip",
    "resolve_prompts": "lasst.prompts", "PromptError": "lasst.prompts",
    "PromptSpec": "lasst.prompts",
    "RunReport": "lasst.report", "CategoryReport": "lasst.report",
    "stylize": "lasst.pipeline", "StylizeResult": "lasst.pipeline",
    "ProgressEvent": "lasst.pipeline", "Cancelled": "lasst.pipeline",
    "run_to_directory": "lasst.pipeline", "OUTPUT_FILES": "lasst.pipeline",
    "make_room": "lasst.testing.synthetic", "write_scannet_pair": "lasst.testing.synthetic",
    "save_tiny_clip": "lasst.testing",
}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'lasst' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value          # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
