"""A worst-case estimate of a run's peak memory, from the scene's size and the settings alone.

It is what a server compares with its budget before a job is queued (and a worker before it
allocates anything), so it must never need torch, the scene's arrays or the model: every term
is a product of counts the settings and the scene's header give. Each term is an upper bound of
what one category's optimisation holds at once; the figures per pixel, per vertex and per CLIP
image are measured orders of magnitude, rounded up (CLIP: ViT-B/32, float32, with gradients).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: Bytes a ray-cast fragment holds per pixel (face index, barycentrics, depth, ray).
FRAGMENT_BYTES_PER_PIXEL = 48
#: Bytes of one rendered RGB float image per pixel, with its gradient and intermediates.
RENDER_BYTES_PER_PIXEL = 3 * 4 * 4
#: CLIP's input resolution: every augmented view is resized to it.
CLIP_INPUT = 224
#: Activations CLIP keeps for the backward pass, per image (ViT-B/32, float32, rounded up).
CLIP_ACTIVATION_BYTES_PER_IMAGE = 40 * 2**20
#: CLIP's weights (ViT-B/32 in float32).
CLIP_WEIGHT_BYTES = 600 * 2**20
#: A scene's arrays per vertex and per face (positions, colours, labels, unit copies, BVH).
SCENE_BYTES_PER_VERTEX = 200
SCENE_BYTES_PER_FACE = 200


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes per part of a run; ``total`` is their sum."""

    parts: dict[str, int]

    @property
    def total(self) -> int:
        return sum(self.parts.values())

    @property
    def largest(self) -> str:
        return max(self.parts, key=self.parts.get)

    def describe(self) -> str:
        mib = self.total / 2**20
        return (f"{mib:,.0f} MiB (largest part: {self.largest}, "
                f"{self.parts[self.largest] / 2**20:,.0f} MiB)")


def _get(settings: Any, name: str, default: Any = 0) -> Any:
    if isinstance(settings, dict):
        return settings.get(name, default)
    return getattr(settings, name, default)


def estimate_peak_memory(n_vertices: int, n_faces: int, settings: Any) -> MemoryEstimate:
    """Worst-case peak bytes of a run on a scene of ``n_vertices`` and ``n_faces``.

    ``settings``: a ``StylizeSettings`` or its ``to_dict()``. Uses Python integers, so absurd
    settings give an absurd (never an overflowing) number.
    """
    g = lambda name, default=0: int(_get(settings, name, default) or 0)  # noqa: E731
    n_views, n_augs = g("n_views", 1), g("n_augs", 1)
    image_px = g("image_size", 224) ** 2
    search_px = g("search_image_size", 64) ** 2
    # Views ray-cast and held at once: the pool, or this iteration's plus those cast ahead.
    ahead = g("render_threads", 1) if _get(settings, "render_ahead", True) else 0
    held_views = max(g("view_pool"), n_views * (1 + ahead))
    search_batch = g("search_batch") or g("search_candidates", 1)
    images = n_views * n_augs
    width, depth, features = g("mlp_width", 256), g("mlp_depth", 4), g("fourier_features", 256)
    encoded = n_vertices * 2 * features * 4
    activations = n_vertices * width * (depth + 1) * 4 * 3
    params = (2 * features * width + depth * width * width + 4 * width) * 4 * 4  # + grad, Adam
    parts = {
        "scene": n_vertices * SCENE_BYTES_PER_VERTEX + n_faces * SCENE_BYTES_PER_FACE,
        "view search": 2 * search_batch * search_px * FRAGMENT_BYTES_PER_PIXEL,
        "fragment pool": (held_views + g("score_views", 1)) * image_px * FRAGMENT_BYTES_PER_PIXEL,
        "renders": n_views * image_px * RENDER_BYTES_PER_PIXEL,
        "augment batches": images * (image_px + CLIP_INPUT**2) * RENDER_BYTES_PER_PIXEL,
        "CLIP": CLIP_WEIGHT_BYTES + images * CLIP_ACTIVATION_BYTES_PER_IMAGE,
        "MLP": encoded + activations + params,
    }
    return MemoryEstimate(parts)
