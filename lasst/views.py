"""Viewpoint sampling: LASST's category-aware search and the Text2Mesh baseline.

All random draws take an explicit `numpy.random.Generator`, created in one seeded place
(`lasst.pipeline`), so a run can be replayed.

Coordinates are those of the normalised mesh (unit ball, z up for scans).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .render import Cameras, RenderContext, category_fraction, rasterize
from .settings import StylizeSettings


def spherical_to_eye(elev: np.ndarray, azim: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Camera positions (B, 3) from elevation measured from +z, azimuth around z, distance."""
    return np.stack([dist * np.sin(elev) * np.cos(azim),
                     dist * np.sin(elev) * np.sin(azim),
                     dist * np.cos(elev)], axis=-1)


def lasst_up(eye: np.ndarray) -> np.ndarray:
    """The paper's up vector (-z·x, -z·y, x²+y²) per camera (B, 3); +y where x = y = 0.

    It is the tangent of the meridian through the camera, pointing towards +z, so the room's
    floor is always at the bottom of the image.
    """
    x, y, z = eye[:, 0], eye[:, 1], eye[:, 2]
    up = np.stack([-z * x, -z * y, x * x + y * y], axis=-1)
    degenerate = np.linalg.norm(up, axis=1) < 1e-9
    up[degenerate] = (0.0, 1.0, 0.0)
    return up


@dataclass(frozen=True)
class ViewSet:
    """Kept LASST views: elev, azim, dist (k,) float64 arrays; target (3,) look-at point;
    ratios (k,) the category's pixel fraction in each."""

    elev: np.ndarray
    azim: np.ndarray
    dist: np.ndarray
    target: np.ndarray
    ratios: np.ndarray

    def __len__(self) -> int:
        return int(self.elev.shape[0])

    def cameras(self, index: np.ndarray, fov: float, size: int) -> Cameras:
        return lasst_cameras(self.elev[index], self.azim[index], self.dist[index], self.target,
                             fov, size)


def lasst_cameras(elev: np.ndarray, azim: np.ndarray, dist: np.ndarray, target: np.ndarray,
                  fov: float, size: int) -> Cameras:
    # The camera orbits the unit-ball centre and looks at `target` (the centre by default).
    eye = spherical_to_eye(elev, azim, dist)
    look = np.broadcast_to(np.asarray(target, dtype=np.float64), eye.shape).copy()
    return Cameras(eye, look, lasst_up(eye), fov, size)


@dataclass(frozen=True)
class ViewSearch:
    """Outcome of the LASST view search."""

    views: ViewSet
    candidates: int
    rounds: int
    bounds: tuple[float, float]


class CategoryNotVisibleError(ValueError):
    """Too few views show the category within the pixel-fraction bounds."""


def search_lasst_views(ctx: RenderContext, face_is_target: torch.Tensor,
                       settings: StylizeSettings, rng: np.random.Generator,
                       target: np.ndarray, alone_ctx: RenderContext | None = None) -> ViewSearch:
    """Draw random upper-hemisphere views; keep those whose category fraction R lies in the
    bounds; widen the bounds by 0.01 per side after each round that leaves fewer than
    `max_views`. Raises CategoryNotVisibleError when fewer than `min_views` are found.

    ratio_mode "visible" counts target pixels in the full room (occlusion-aware); "alone" renders
    `alone_ctx` (the category's faces alone) as the reference did.
    """
    lo, hi = settings.ratio_min, settings.ratio_max
    kept_e, kept_a, kept_d, kept_r = [], [], [], []
    total = 0
    rounds = 0
    n = settings.search_candidates
    d_lo, d_hi = settings.camera_distance
    for rounds in range(1, settings.search_rounds + 1):
        elev = rng.uniform(0.0, math.pi / 2, n)
        azim = rng.uniform(0.0, 2 * math.pi, n)
        dist = rng.uniform(d_lo, d_hi, n)
        cams = lasst_cameras(elev, azim, dist, target, settings.fov, settings.search_image_size)
        if settings.ratio_mode == "alone":
            if alone_ctx is None:
                raise ValueError("ratio_mode 'alone' needs the category's own render context")
            ratio = rasterize(alone_ctx, cams).hit.flatten(1).float().mean(1).numpy()
        else:
            ratio = category_fraction(rasterize(ctx, cams), face_is_target).numpy()
        total += n
        ok = (ratio > lo) & (ratio < hi)
        kept_e.append(elev[ok])
        kept_a.append(azim[ok])
        kept_d.append(dist[ok])
        kept_r.append(ratio[ok])
        if sum(len(k) for k in kept_e) >= settings.max_views:
            break
        lo, hi = max(0.0, lo - 0.01), min(1.0, hi + 0.01)
    e, a, d, r = (np.concatenate(k)[: settings.max_views] for k in (kept_e, kept_a, kept_d, kept_r))
    if len(e) < settings.min_views:
        raise CategoryNotVisibleError(
            f"only {len(e)} of {total} candidate views show the category in "
            f"{lo:.2f} < R < {hi:.2f} of the image (need {settings.min_views}); it is too small "
            f"or too hidden to be styled from this mesh")
    return ViewSearch(ViewSet(e, a, d, np.asarray(target, dtype=np.float64), r), total, rounds,
                      (lo, hi))


def jittered_lasst_cameras(views: ViewSet, settings: StylizeSettings, rng: np.random.Generator
                           ) -> Cameras:
    """Pick `n_views` kept views at random (without replacement where possible) and jitter them:
    elevation std `elev_jitter`, azimuth std `azim_jitter`."""
    k = settings.n_views
    idx = rng.choice(len(views), size=k, replace=len(views) < k)
    elev = np.clip(views.elev[idx] + rng.normal(0, settings.elev_jitter, k), 0.0, math.pi / 2)
    azim = views.azim[idx] + rng.normal(0, settings.azim_jitter, k)
    return lasst_cameras(elev, azim, views.dist[idx], views.target, settings.fov,
                         settings.image_size)


def text2mesh_cameras(settings: StylizeSettings, rng: np.random.Generator) -> Cameras:
    """Text2Mesh's blind sampling: a front view plus views drawn around it (elevation std
    pi/std, azimuth std 2pi/std), radius `text2mesh_radius`, fixed up vector +y."""
    k = settings.n_views
    std = settings.text2mesh_std
    elev = np.concatenate([[0.0], rng.normal(0.0, math.pi / std, k - 1)])
    azim = np.concatenate([[0.0], rng.normal(0.0, 2 * math.pi / std, k - 1)])
    r = settings.text2mesh_radius
    eye = np.stack([r * np.cos(elev) * np.sin(azim), r * np.sin(elev),
                    r * np.cos(elev) * np.cos(azim)], axis=-1)
    up = np.tile([0.0, 1.0, 0.0], (k, 1))
    # Looking straight along +-y with up +y is degenerate; nudge such views.
    parallel = np.abs(np.cos(elev)) < 1e-6
    eye[parallel, 2] += 1e-3
    return Cameras(eye, np.zeros_like(eye), up, settings.fov, settings.image_size)


def overview_cameras(size: int, fov: float, count: int = 6, distance: float = 1.9) -> Cameras:
    """Fixed views of the whole room for before/after grids: one from above, the rest around it
    at 40 degrees from the vertical."""
    elev = np.array([0.0] + [math.radians(40)] * (count - 1))
    azim = np.array([0.0] + [2 * math.pi * i / (count - 1) + math.pi / 4 for i in range(count - 1)])
    dist = np.full(count, distance)
    return lasst_cameras(elev, azim, dist, np.zeros(3), fov, size)
