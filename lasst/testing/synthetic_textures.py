"""A scan-like textured room whose atlas holds detail its vertices cannot: for tests and
benchmarks of textured outputs (``lasst.scene.texel``, ``lasst.texel_style``)."""

from __future__ import annotations

import dataclasses

import numpy as np

from lasst.scene.textured import sample_texture
from lasst.testing.synthetic_scans import ScanRoom, make_scan_room


def detailed_scan_room(seed: int = 5, scale: int = 4, step: float = 1.0) -> ScanRoom:
    """:func:`make_scan_room` (single-sided walls, one chart a surface, seams between them)
    over coarse faces (``step`` metres), its atlas enlarged ``scale`` times (2048² at 4, each
    surface's chart 64·scale texels) with a one-texel checker and noise over every chart."""
    room = make_scan_room(seed=seed, step=step)
    rng = np.random.default_rng(seed)
    big = np.repeat(np.repeat(room.image.astype(np.float64), scale, 0), scale, 1)
    yy, xx = np.mgrid[0:big.shape[0], 0:big.shape[1]]
    pattern = ((xx + yy) % 2 * 2 - 1)[:, :, None] * 18 + rng.normal(0, 10, big.shape)
    image = np.clip(big + pattern, 0, 255).round().astype(np.uint8)
    return dataclasses.replace(room, image=image, colors=sample_texture(image, room.uv))
