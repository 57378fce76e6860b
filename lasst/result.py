"""`StylizeResult`: what `lasst.pipeline.stylize` returns and `lasst.outputs` writes.

It lives below both so that neither imports the other back.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .report import CategoryReport, SkippedCategory
from .scene import Scene
from .settings import StylizeSettings


@dataclass
class StylizeResult:
    """colors: (n, 3) float32 final vertex colours, in the input's vertex order."""

    scene: Scene
    colors: np.ndarray
    categories: list[CategoryReport]
    settings: StylizeSettings
    model_id: str
    precision: str
    device: str
    warnings: list[str] = field(default_factory=list)
    mlp_precision: str = "float32"   # what the VCDN ran in (settings.mlp_precision may say auto)
    skipped: list[SkippedCategory] = field(default_factory=list)   # left unstyled, with why
    #: (H, W, 3) uint8: the styled texture of a run with color_space="texture"; None otherwise
    texture: np.ndarray | None = None
