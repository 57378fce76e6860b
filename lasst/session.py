"""The environment of one run, shared by every category: the normalised mesh, its render
contexts, the encoded forbidden prompts, the augmentations, the evaluation views, the seeded
generators and the thread count."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .cancel import checkpoint
from .clip import ClipAugment, ClipGuide
from .compiling import prepare_kernels
from .prompts import PromptSpec
from .render import (Fragments, HitFragments, RenderContext, category_faces, interpolate,
                     rasterize_hits)
from .scene import Scene
from .settings import StylizeSettings
from .vcdn import mlp_uses_bf16
from .views import evaluation_cameras


def normalize_vertices(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Working copy in the unit ball: (v - mean) / max distance. Returns (unit, centre, scale)."""
    centre = vertices.mean(axis=0)
    scale = float(np.linalg.norm(vertices - centre, axis=1).max())
    if not math.isfinite(scale) or scale <= 0:
        raise ValueError("the mesh is degenerate: all vertices coincide")
    return (vertices - centre) / scale, centre, scale


# Streams of one category's randomness, told apart in its seed sequence.
_VIEW_STREAM, _NETWORK_STREAM, _AUGMENT_STREAM = 0, 1, 2


def seeded(settings: StylizeSettings, category_id: int
           ) -> tuple[np.random.Generator, torch.Generator]:
    """The one place a run's randomness comes from: per category, a numpy generator for views
    and a torch generator for the network, both derived from the seed and the category's id
    only (not its place in the run), so a category's draws do not depend on which other
    categories the run styles; torch's global generator (kornia's augmentations) is reseeded
    the same way."""
    def state(stream: int) -> int:
        seq = np.random.SeedSequence([settings.seed, category_id, stream])
        return int(seq.generate_state(1, dtype=np.uint64)[0] >> 1)

    torch.manual_seed(state(_AUGMENT_STREAM))
    return (np.random.default_rng([settings.seed, category_id, _VIEW_STREAM]),
            torch.Generator().manual_seed(state(_NETWORK_STREAM)))


def physical_cores() -> int:
    """Physical cores this process may run on (hyper-threads counted once)."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return max(1, (os.cpu_count() or 2) // 2)
    cores = set()
    for cpu in cpus:
        base = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology")
        try:
            cores.add((base.joinpath("physical_package_id").read_text().strip(),
                       base.joinpath("core_id").read_text().strip()))
        except OSError:
            cores.add(("", str(cpu)))
    return max(1, len(cores))


def configure_threads(settings: StylizeSettings) -> int:
    """Set torch's intra-op threads: `settings.threads`, or all physical cores for 0 (more
    threads than cores only add contention in matrix products). Returns the count."""
    n = settings.threads or physical_cores()
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n


class RunSession:
    """State shared by every category of one run."""

    def __init__(self, scene: Scene, settings: StylizeSettings, clip: ClipGuide,
                 log: Callable[[str], None] | None = None) -> None:
        self.scene = scene
        self.settings = settings
        self.clip = clip
        self.device = clip.device
        # compiled CLIP tower and VCDN (or eager ones), compiled at most once per process
        self.kernels = prepare_kernels(clip, settings, mlp_uses_bf16(settings, clip.device), log)
        self.unit, self.centre, self.scale = normalize_vertices(scene.vertices)
        self.ctx = RenderContext(self.unit, scene.faces, settings.cull_back_faces,
                                 settings.cull_rule)
        checkpoint("loading")
        self.forbidden = (clip.encode_text(list(settings.forbidden)) if settings.forbidden
                          else None)
        self.augments = self.build_augments(fused=True)
        self._released_ctx = self.ctx if (settings.cull_back_faces and settings.cull_rule
                                          == "face") else None
        self.background = torch.tensor(settings.background, dtype=torch.float32,
                                       device=self.device)
        self._evaluation: dict[int, HitFragments] = {}

    def build_augments(self, fused: bool) -> list[ClipAugment]:
        """One augmentation per batch: the first (and any beyond the second) at crop_scale,
        the second by second_crop_schedule (its scale at iteration 0)."""
        s = self.settings
        scales = [self.second_crop_at(0) if b == 1 else s.crop_scale for b in range(s.n_augs)]
        return [ClipAugment(self.clip, scale, s.perspective_p, s.perspective_distortion,
                            fused=fused) for scale in scales]

    def second_crop_at(self, iteration: int) -> tuple[float, float]:
        """The second batch's crop scale range at `iteration` (0-based): annealed, one scale
        from the highest down by (highest - lowest)/iterations per iteration (the released
        script); fixed at the highest; or the whole range."""
        s = self.settings
        lo, hi = s.second_crop_scale
        if s.second_crop_schedule == "range":
            return (lo, hi)
        if s.second_crop_schedule == "fixed":
            return (hi, hi)
        scale = max(lo, hi - iteration * (hi - lo) / s.iterations)
        return (scale, scale)

    def set_iteration(self, iteration: int) -> None:
        """Put the augmentations in the state of `iteration` (the second batch's crop)."""
        if len(self.augments) > 1:
            self.augments[1].set_crop_scale(self.second_crop_at(iteration))

    def category_faces(self, category_id: int, rule: str | None = None) -> np.ndarray:
        """(m,) bool faces of a category by `rule` (default: the run's `category_faces`)."""
        return category_faces(self.scene.faces, self.scene.labels, category_id,
                              rule or self.settings.category_faces)

    def alone_context(self, face_is_target: np.ndarray, cull: bool | None = None
                      ) -> RenderContext:
        """A render context of the target faces alone (the released pixel-fraction measure)."""
        cull = self.settings.cull_back_faces if cull is None else cull
        if face_is_target.all() and cull == self.ctx.cull_back_faces:
            return self.ctx
        return RenderContext(self.unit, self.scene.faces[face_is_target], cull,
                             self.settings.cull_rule)

    def render(self, colors: torch.Tensor, fragments: Fragments | HitFragments) -> torch.Tensor:
        """(B, 3, H, W) renders of per-vertex `colors` (n, 3) through `fragments`."""
        return interpolate(colors, fragments, self.background).permute(0, 3, 1, 2)

    def target_embedding(self, spec: PromptSpec) -> torch.Tensor:
        if spec.image is not None:
            return self.clip.encode_style_image(spec.image)[0]
        return self.clip.encode_text([self.settings.text_template.format(spec.text)])[0]

    def evaluation_fragments(self, category_id: int) -> HitFragments:
        """Fragments of the category's evaluation views: chosen from the scene, the category
        and the seed only, rendered with back faces culled, whatever the run's settings."""
        frags = self._evaluation.get(category_id)
        if frags is None:
            # the released mask and culling rule, whatever the run's settings
            is_cat = self.category_faces(category_id, "all")
            alone = RenderContext(self.unit, self.scene.faces[is_cat], True) if is_cat.any() \
                else None
            if self._released_ctx is None:
                self._released_ctx = RenderContext(self.unit, self.scene.faces, True)
            full = self._released_ctx
            if alone is None:
                from .views import EVALUATION_IMAGE_SIZE, overview_cameras

                cams = overview_cameras(EVALUATION_IMAGE_SIZE, math.pi / 3)
            else:
                cams = evaluation_cameras(alone, self.settings.seed, category_id,
                                          self.settings.score_views)
            frags = rasterize_hits(full, cams)
            self._evaluation[category_id] = frags
        return frags

    @torch.no_grad()
    def clip_score(self, colors: torch.Tensor, fragments: HitFragments,
                   target: torch.Tensor) -> float:
        """cos(mean CLIP embedding of the renders, target)."""
        emb = self.clip.encode_images(self.render(colors, fragments.to(self.device)))
        return float(torch.nn.functional.cosine_similarity(emb.mean(0), target, dim=0))
