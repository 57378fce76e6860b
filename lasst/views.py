"""Viewpoint sampling: LASST's category-aware search and the Text2Mesh baseline.

All random draws take an explicit `numpy.random.Generator`, created in one seeded place
(`lasst.session`), so a run can be replayed.

Coordinates are those of the normalised mesh (unit ball, z up for scans).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from .cancel import checkpoint
from .render import INVALID_ID, Cameras, RenderContext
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
    """Kept LASST views: elev, azim, dist, fov (k,) float64 arrays (fov: the field of view the
    view was measured with); target (3,) look-at point; ratios (k,) the category's pixel
    fraction in each."""

    elev: np.ndarray
    azim: np.ndarray
    dist: np.ndarray
    fov: np.ndarray
    target: np.ndarray
    ratios: np.ndarray

    def __len__(self) -> int:
        return int(self.elev.shape[0])

    def cameras(self, index: np.ndarray, fov: float, size: int) -> Cameras:
        return lasst_cameras(self.elev[index], self.azim[index], self.dist[index], self.target,
                             fov, size)


def lasst_cameras(elev: np.ndarray, azim: np.ndarray, dist: np.ndarray, target: np.ndarray,
                  fov: "float | np.ndarray", size: int) -> Cameras:
    # The camera orbits the unit-ball centre and looks at `target` (the centre by default).
    eye = spherical_to_eye(elev, azim, dist)
    look = np.broadcast_to(np.asarray(target, dtype=np.float64), eye.shape).copy()
    return Cameras(eye, look, lasst_up(eye), fov, size)


@dataclass(frozen=True)
class ViewSearch:
    """Outcome of the LASST view search: the kept views, the candidates drawn, the attempts
    made and the ratio bounds in force at the end (wider than the configured ones only if an
    attempt failed)."""

    views: ViewSet
    candidates: int
    attempts: int
    bounds: tuple[float, float]
    # the bounds as computed, unrounded: where search_bounds="carry_over" starts the next category
    end_bounds: tuple[float, float] = (0.0, 1.0)


class CategoryNotVisibleError(ValueError):
    """Too few views show the category within the pixel-fraction bounds; `search` is the
    search that found them (None where no search ran)."""

    def __init__(self, message: str, search: "ViewSearch | None" = None) -> None:
        super().__init__(message)
        self.search = search


# With search_fov="folded" a field of view can come out (numerically) zero; the image of a
# negative angle is the positive one's turned by 180 degrees, with the same category fraction.
_MIN_FOV = 1e-3


def candidate_fov(settings: StylizeSettings, rng: np.random.Generator, n: int) -> np.ndarray:
    """Field of view of `n` candidates. released: pi/2 (1 - |N(0, pi/6)|) clamped to [0, pi],
    so a draw past one unit gives 0, a degenerate view (`released_search` counts it as drawn
    and rejected); folded: the same taken by magnitude; training: `fov`."""
    if settings.search_fov == "training":
        return np.full(n, settings.fov)
    fov = math.pi / 2 * (1 - np.abs(rng.normal(0.0, math.pi / 6, n)))
    if settings.search_fov == "released":
        return np.clip(fov, 0.0, math.pi)
    return np.clip(np.abs(fov), _MIN_FOV, math.pi / 2)


FractionOf = Callable[[Cameras], np.ndarray]


def fraction_measure(ctx: RenderContext, face_is_target: torch.Tensor,
                     alone_ctx: RenderContext | None, ratio_mode: str) -> FractionOf:
    """The pixel fraction R of a batch of cameras: of `alone_ctx` (the category's faces
    alone) covering the image ("alone"), or of target faces seen in the full room
    ("visible")."""
    # only which face each pixel sees matters here: the ray cast's face ids, no fragments
    if ratio_mode == "alone":
        if alone_ctx is None:
            raise ValueError("ratio_mode 'alone' needs the category's own render context")
        return lambda cams: (alone_ctx.cast(cams)[0] != INVALID_ID).reshape(
            len(cams), -1).mean(axis=1)
    target = np.append(np.asarray(face_is_target, dtype=bool), False)   # a miss: not target

    def visible(cams: Cameras) -> np.ndarray:
        face = ctx.cast(cams)[0].astype(np.int64)
        face[face == INVALID_ID] = -1
        return target[face].reshape(len(cams), -1).mean(axis=1)
    return visible


def released_search(fraction: FractionOf, settings: StylizeSettings, rng: np.random.Generator,
                    target: np.ndarray, keep: int | None = None,
                    start: tuple[float, float] | None = None, held: bool = True) -> ViewSearch:
    """The released view search: `max_views` attempts; an attempt draws candidates (upper
    hemisphere, random field of view) until the first whose fraction lies strictly inside
    the bounds, which it keeps; an attempt whose `search_candidates` all fail keeps nothing
    and widens the bounds by 0.01 per side. Candidates are cast `search_batch` at a time and
    examined in the order drawn, so the outcome is that of drawing them one by one.
    `keep` stops early once that many views are kept. The bounds start at `start` (default
    ratio_min, ratio_max); `held` keeps them inside [0, 1] as they widen (the released code
    does not: its lower bound goes negative)."""
    lo, hi = start if start is not None else (settings.ratio_min, settings.ratio_max)
    d_lo, d_hi = settings.camera_distance
    limit = settings.max_views if keep is None else min(keep, settings.max_views)
    kept: list[tuple[float, float, float, float, float]] = []
    attempts = drawn = in_attempt = 0
    batch: tuple[np.ndarray, ...] = ()
    pos = 0
    while attempts < settings.max_views and len(kept) < limit:
        if not batch or pos == len(batch[0]):
            checkpoint("the view search")
            n = settings.search_batch
            elev = rng.uniform(0.0, math.pi / 2, n)
            azim = rng.uniform(0.0, 2 * math.pi, n)
            dist = rng.uniform(d_lo, d_hi, n)
            fov = candidate_fov(settings, rng, n)
            # a zero field of view sees one point in every pixel: never inside the bounds
            ratio = np.full(n, np.nan)
            seen = fov > 0
            if seen.any():
                ratio[seen] = fraction(lasst_cameras(elev[seen], azim[seen], dist[seen], target,
                                                     fov[seen], settings.search_image_size))
            batch, pos = (elev, azim, dist, fov, ratio), 0
        ratio = batch[4]
        budget = settings.search_candidates - in_attempt
        window = ratio[pos:pos + budget]
        fits = np.flatnonzero((window > lo) & (window < hi))
        if len(fits):
            j = pos + int(fits[0])
            drawn += j - pos + 1
            kept.append(tuple(float(x[j]) for x in batch))
            attempts += 1
            in_attempt = 0
            pos = j + 1
            continue
        drawn += len(window)
        in_attempt += len(window)
        pos += len(window)
        if in_attempt == settings.search_candidates:
            attempts += 1
            in_attempt = 0
            lo, hi = lo - 0.01, hi + 0.01
            if held:
                lo, hi = max(0.0, lo), min(1.0, hi)
    cols = np.array(kept, dtype=np.float64).reshape(-1, 5)
    views = ViewSet(cols[:, 0], cols[:, 1], cols[:, 2], cols[:, 3],
                    np.asarray(target, dtype=np.float64), cols[:, 4])
    return ViewSearch(views, drawn, attempts, (round(lo, 10), round(hi, 10)), (lo, hi))


def search_lasst_views(ctx: RenderContext, face_is_target: torch.Tensor,
                       settings: StylizeSettings, rng: np.random.Generator,
                       target: np.ndarray, alone_ctx: RenderContext | None = None,
                       start: tuple[float, float] | None = None) -> ViewSearch:
    """`released_search` with the run's measure, from `start` (the previous category's end
    bounds under search_bounds="carry_over"); raises CategoryNotVisibleError, carrying the
    search, when fewer than `min_views` views are kept."""
    fraction = fraction_measure(ctx, face_is_target, alone_ctx, settings.ratio_mode)
    held = settings.search_bounds == "independent"
    out = released_search(fraction, settings, rng, target, start=None if held else start,
                          held=held)
    if len(out.views) < settings.min_views:
        lo, hi = out.bounds
        raise CategoryNotVisibleError(
            f"only {len(out.views)} of {out.candidates} candidate views show the category in "
            f"{lo:.2f} < R < {hi:.2f} of the image (need {settings.min_views}); it is too small "
            f"or too hidden to be styled from this mesh", out)
    return out


def jittered_lasst_cameras(views: ViewSet, settings: StylizeSettings, rng: np.random.Generator
                           ) -> Cameras:
    """Pick `n_views` kept views at random (with replacement, as released, unless
    `views_with_replacement` is off and enough are kept) and jitter them: elevation std
    `elev_jitter` clamped to [0, pi], azimuth std `azim_jitter` clamped to [0, 2pi] (as
    released; free with `azim_clamp` off); rendered at `fov`."""
    k = settings.n_views
    replace = settings.views_with_replacement or len(views) < k
    idx = rng.choice(len(views), size=k, replace=replace)
    elev = np.clip(views.elev[idx] + rng.normal(0, settings.elev_jitter, k), 0.0, math.pi)
    azim = views.azim[idx] + rng.normal(0, settings.azim_jitter, k)
    if settings.azim_clamp:
        azim = np.clip(azim, 0.0, 2 * math.pi)
    return lasst_cameras(elev, azim, views.dist[idx], views.target, settings.fov,
                         settings.image_size)


def text2mesh_cameras(settings: StylizeSettings, rng: np.random.Generator) -> Cameras:
    """Text2Mesh's blind sampling: a front view plus views drawn around it (elevation std
    pi/std, azimuth std 2pi/std), radius `text2mesh_radius`, fixed up vector +y. The front
    view lies on +x (the released sampler: eye (r cos e cos a, r sin e, r cos e sin a)) or
    on +z (`text2mesh_front="z"`: (r cos e sin a, r sin e, r cos e cos a)). The sampler was made
    for y-up objects; `text2mesh_up="z"` turns the whole rig a quarter turn about x
    ((x, y, z) -> (x, -z, y), up +z) so a z-up room is seen upright."""
    k = settings.n_views
    std = settings.text2mesh_std
    elev = np.concatenate([[0.0], rng.normal(0.0, math.pi / std, k - 1)])
    azim = np.concatenate([[0.0], rng.normal(0.0, 2 * math.pi / std, k - 1)])
    r = settings.text2mesh_radius
    along, across = np.cos(azim), np.sin(azim)
    if settings.text2mesh_front == "z":
        along, across = across, along
    eye = np.stack([r * np.cos(elev) * along, r * np.sin(elev), r * np.cos(elev) * across],
                   axis=-1)
    up = np.tile([0.0, 1.0, 0.0], (k, 1))
    # Looking straight along +-y with up +y is degenerate; nudge such views.
    parallel = np.abs(np.cos(elev)) < 1e-6
    eye[parallel, 0 if settings.text2mesh_front == "x" else 2] += 1e-3
    if settings.text2mesh_up == "z":
        eye = np.stack([eye[:, 0], -eye[:, 2], eye[:, 1]], axis=-1)
        up = np.tile([0.0, 0.0, 1.0], (k, 1))
    return Cameras(eye, np.zeros_like(eye), up, settings.fov, settings.image_size)


# The evaluation views of clip_score_eval: the released search with these fixed parameters,
# seeded by the run's seed and the category only, so every setting of a scene is scored on
# the same views.
EVALUATION_STREAM = 0x6576616C
EVALUATION_IMAGE_SIZE = 224


def evaluation_cameras(alone_ctx: RenderContext, seed: int, category_id: int, count: int
                       ) -> Cameras:
    """`count` evaluation views of a category (rendered alone with back faces culled for the
    fraction), at 224 px and field of view pi/3; whole-room overview views stand in if the
    category is never seen."""
    defaults = StylizeSettings()
    rng = np.random.default_rng([seed, category_id, EVALUATION_STREAM])
    fraction = fraction_measure(alone_ctx, torch.ones(0, dtype=torch.bool), alone_ctx, "alone")
    found = released_search(fraction, defaults, rng, np.zeros(3), keep=count)
    if len(found.views) == 0:
        return overview_cameras(EVALUATION_IMAGE_SIZE, defaults.fov, count=max(count, 2))
    return found.views.cameras(np.arange(len(found.views)), defaults.fov, EVALUATION_IMAGE_SIZE)


def overview_cameras(size: int, fov: float, count: int = 6, distance: float = 1.9) -> Cameras:
    """Fixed views of the whole room for before/after grids: one from above, the rest around it
    at 40 degrees from the vertical."""
    elev = np.array([0.0] + [math.radians(40)] * (count - 1))
    azim = np.array([0.0] + [2 * math.pi * i / (count - 1) + math.pi / 4 for i in range(count - 1)])
    dist = np.full(count, distance)
    return lasst_cameras(elev, azim, dist, np.zeros(3), fov, size)
