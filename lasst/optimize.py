"""One category's optimisation (`CategoryRun`): a VCDN restyles the target's vertices against
CLIP, seen through renders of the whole room from the target's views."""

from __future__ import annotations

import collections
import contextlib
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from .cancel import checkpoint
from .losses import forbidden_loss, hsv_loss, rgb_loss, semantic_loss
from .prompts import PromptError, PromptSpec
from .render import Cameras, HitFragments, rasterize_hits
from .report import UNCHANGED_BELOW, CategoryReport, KeptView
from .run_env import RunEnv, seeded
from .settings import StylizeSettings
from .vcdn import VCDN, mlp_uses_bf16, stylized_colors
from .views import (CategoryNotVisibleError, ViewSearch, jittered_lasst_cameras,
                    search_lasst_views, text2mesh_cameras)

# clip_score_train averages the training score over this many final iterations.
TRAIN_SCORE_ITERATIONS = 10


@dataclass(frozen=True)
class RunTarget:
    """What one optimisation styles: a category (semantic mask) or, with mask="none", the
    whole room under all prompts joined into one.

    free: vertex indices the network may change. face_is_target: (m,) faces whose pixel
    fraction selects views. scored: the categories whose evaluation score is reported.
    """

    name: str
    id: int
    spec: PromptSpec
    free: np.ndarray
    face_is_target: np.ndarray
    scored: tuple[PromptSpec, ...]


def run_targets(run_env: RunEnv, specs: list[PromptSpec]) -> list[RunTarget]:
    """Per category, or with mask="none" the released single run: prompts joined ("a room with
    p1,p2"), every vertex free, views chosen by the whole room's coverage."""
    labels, n = run_env.scene.labels, len(run_env.scene.vertices)
    if run_env.settings.mask != "none":
        return [RunTarget(s.category.name, s.category.id, s,
                          np.flatnonzero(labels == s.category.id),
                          run_env.category_faces(s.category.id), (s,)) for s in specs]
    if len(specs) > 1 and any(s.image is not None for s in specs):
        raise PromptError("mask=none joins the prompts into one text; a style image cannot be "
                          "joined with other prompts")
    joint = specs[0] if len(specs) == 1 else PromptSpec(
        specs[0].category, text=",".join(s.text for s in specs))
    return [RunTarget("room", 0, joint, np.arange(n), np.ones(len(run_env.scene.faces), bool),
                      tuple(specs))]


def _no_timer(stage: str):
    return contextlib.nullcontext()


def _leaf(x: torch.Tensor) -> torch.Tensor:
    return x.detach().requires_grad_(True)


class CategoryRun:
    """One target's optimisation, as small stages that `stylize` and `lasst bench` share.

    An iteration runs the forward stages with a detached leaf between each (MLP -> render ->
    augment -> CLIP -> loss) and then the backward passes stage by stage in reverse: the same
    gradients as one `loss.backward()` (the chain rule, applied explicitly), but each stage's
    forward and backward time can be measured where it is spent.
    """

    def __init__(self, run_env: RunEnv, colors: torch.Tensor, target: RunTarget, index: int,
                 count: int, log: Callable[[str], None] | None = None,
                 start_bounds: tuple[float, float] | None = None) -> None:
        """`start_bounds`: where the view search's bounds start under
        search_bounds="carry_over" (the previous category's end bounds)."""
        log = log or (lambda msg: None)
        settings, device = run_env.settings, run_env.device
        self.run_env, self.settings, self.device = run_env, settings, device
        self.clip = run_env.clip
        self.target, self.spec, self.index, self.count = target, target.spec, index, count
        self.colors = colors
        t0 = time.perf_counter()
        # the category's own streams: its result does not depend on the other categories
        self.rng, gen = seeded(settings, target.id)
        self.free = target.free
        look = (run_env.unit[target.free].mean(axis=0) if settings.look_at == "category"
                else np.zeros(3))
        self.search: ViewSearch | None = None
        if settings.sampling == "lasst":
            alone = (run_env.alone_context(target.face_is_target)
                     if settings.ratio_mode == "alone" else None)
            try:
                self.search = search_lasst_views(run_env.ctx, torch.from_numpy(
                    target.face_is_target), settings, self.rng, look, alone, start_bounds)
            except CategoryNotVisibleError as exc:
                raise CategoryNotVisibleError(f"category '{target.name}': {exc}",
                                              exc.search) from None
            log(f"{target.name}: {len(self.free)} vertices, {len(self.search.views)} views kept "
                f"of {self.search.candidates} candidates in {self.search.attempts} attempts, "
                f"bounds {self.search.bounds[0]:.2f}-{self.search.bounds[1]:.2f}")
        else:
            log(f"{target.name}: {len(self.free)} vertices, Text2Mesh views")

        checkpoint("the view search")
        self.embedding = run_env.target_embedding(self.spec)
        self.free_t = torch.from_numpy(self.free).to(device)
        self.initial = colors[self.free_t].clone()
        self.net = self.build_network(gen).to(device)
        self.mlp_bf16 = mlp_uses_bf16(settings, device)
        self.prepare_inputs()
        params = [p for n, p in self.net.named_parameters() if not n.startswith("displacement")]
        self.optimizer = torch.optim.Adam(params, lr=settings.lr)
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, settings.lr_step,
                                                         settings.lr_gamma)
        self.scored = []
        for s in target.scored:
            checkpoint("the evaluation views")
            self.scored.append((s, run_env.target_embedding(s),
                                run_env.evaluation_fragments(s.category.id)))
        checkpoint("the evaluation views")
        self.score_before = self.evaluation_score(colors)
        checkpoint("the evaluation views")
        self.train_scores: collections.deque[float] = collections.deque(
            maxlen=TRAIN_SCORE_ITERATIONS)

        self.pool: HitFragments | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._pending: collections.deque[Future] = collections.deque()
        self._cast_iterations = 0       # iterations whose views were drawn and sent to a cast
        self.start_rendering()
        self.preprocess_seconds = time.perf_counter() - t0
        self.optimize_seconds = 0.0
        self.losses: dict[str, float] = {}
        self.forward_colors: torch.Tensor | None = None

    # -- set-up a benchmark may replace -------------------------------------------------------
    def build_network(self, generator: torch.Generator) -> VCDN:
        s = self.settings
        return VCDN(s.fourier_features, s.fourier_sigma, s.mlp_width, s.mlp_depth,
                    s.progressive_encoding, generator=generator, schedule=s.progressive_schedule,
                    band_order=s.band_order)

    def prepare_inputs(self) -> None:
        """The Fourier features of the free vertices, computed once (they never change)."""
        points = torch.from_numpy(self.run_env.unit[self.free].astype(np.float32)).to(self.device)
        with torch.no_grad():
            self.encoded = self.net.encode(points)
        if self.mlp_bf16:
            self.encoded = self.encoded.to(torch.bfloat16)

    def start_rendering(self) -> None:
        if self.settings.view_pool:
            self.pool = self._build_pool(self.settings.view_pool)
        elif self.settings.render_ahead:
            self._executor = ThreadPoolExecutor(max_workers=self.settings.render_threads,
                                                thread_name_prefix="lasst-raycast")

    # -- stages --------------------------------------------------------------------------------
    def draw_cameras(self) -> Cameras:
        """This iteration's views (the only use of the category's view generator in the loop)."""
        if self.settings.sampling == "lasst":
            return jittered_lasst_cameras(self.search.views, self.settings, self.rng)
        return text2mesh_cameras(self.settings, self.rng)

    def _build_pool(self, size: int) -> HitFragments:
        chunks, drawn = [], 0
        while drawn < size:
            checkpoint("the view pool")
            cams = self.draw_cameras()
            cams = cams[: size - drawn]
            chunks.append(rasterize_hits(self.run_env.ctx, cams))
            drawn += len(cams)
        return HitFragments.concat(chunks)

    def fragments(self, it: int) -> HitFragments:
        """Fragments of iteration `it`'s views: from the pool, from a ray cast started during
        an earlier iteration (up to `render_threads` iterations ahead, views drawn in iteration
        order), or cast now."""
        if self.pool is not None:
            pick = self.rng.choice(len(self.pool), size=self.settings.n_views, replace=False)
            return self.pool.select(pick).to(self.device, non_blocking=True)
        if self._executor is None:
            return rasterize_hits(self.run_env.ctx, self.draw_cameras()).to(self.device)
        self._cast_ahead(1)
        frags = self._pending.popleft().result()
        self._cast_ahead(self.settings.render_threads)
        return frags.to(self.device)

    def _cast_ahead(self, depth: int) -> None:
        """Send casts until `depth` are in flight or every iteration's views are drawn."""
        while len(self._pending) < depth and self._cast_iterations < self.settings.iterations:
            self._pending.append(self._executor.submit(rasterize_hits, self.run_env.ctx,
                                                       self.draw_cameras()))
            self._cast_iterations += 1

    def mlp(self) -> torch.Tensor:
        """All vertex colours (n, 3) with the target's stylised by the network."""
        with self._mlp_precision():
            residual = self.run_env.kernels.vcdn(self.net, self.encoded)
        return self.colors.index_put((self.free_t,), stylized_colors(self.initial,
                                                                    residual.float()))

    def render(self, styled: torch.Tensor, frags: HitFragments) -> torch.Tensor:
        """(B, 3, H, W) renders of what `mlp` returned (here per-vertex colours)."""
        return self.run_env.render(styled, frags)

    def _mlp_precision(self):
        return (torch.autocast(self.device.type, dtype=torch.bfloat16) if self.mlp_bf16
                else contextlib.nullcontext())

    def augment(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The augmentation batches, concatenated into one batch (one CLIP call)."""
        return [torch.cat([augment(images) for augment in self.run_env.augments])]

    def loss(self, embeddings: torch.Tensor, full: torch.Tensor
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        settings = self.settings
        emb = embeddings.view(settings.n_augs, settings.n_views, -1)
        sems = [semantic_loss(emb[b], self.embedding) for b in range(settings.n_augs)]
        self.semantic_first = sems[0].detach()
        sem = sum(sems)
        loss = sem
        forb = torch.zeros((), device=self.device)
        if self.run_env.forbidden is not None:
            forb = sum(forbidden_loss(emb[b], self.run_env.forbidden, settings.forbidden_weight)
                       for b in range(settings.n_augs))
            loss = loss + forb
        reg = regularizer(settings, full[self.free_t], self.initial, self.device)
        loss = loss + reg
        return loss, {"semantic": sem, "forbidden": forb, "regularization": reg}

    def iteration(self, it: int, timer=None) -> dict[str, float]:
        """One optimisation step; returns its losses. `timer(stage)` (a `StageTimer`) is
        entered around every piece of work."""
        timer = timer or _no_timer
        t = time.perf_counter()
        settings = self.settings
        self.net.set_step(it, settings.iterations)
        self.run_env.set_iteration(it)
        with timer("render"):
            frags = self.fragments(it)
        with timer("mlp"):
            full = self.mlp()
        full_in = _leaf(full)
        # the colours of this forward pass, before its step: what the released code exports
        # after the last iteration
        self.forward_colors = full_in.detach()
        with timer("render"):
            images = self.render(full_in, frags)
        images_in = _leaf(images)
        with timer("augment"):
            batches = self.augment(images_in)
        batches_in = [_leaf(b) for b in batches]
        with timer("clip"):
            embs = [self.clip.encode_images(b, normalized=True) for b in batches_in]
        embs_in = [_leaf(e) for e in embs]
        with timer("loss"):
            loss, parts = self.loss(torch.cat(embs_in), full_in)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
        with timer("clip"):
            torch.autograd.backward(embs, [e.grad for e in embs_in])
        with timer("augment"):
            torch.autograd.backward(batches, [b.grad for b in batches_in])
        with timer("render"):
            images.backward(images_in.grad)
        with timer("mlp"):
            full.backward(full_in.grad)
        with timer("loss"):
            self.optimizer.step()
            self.scheduler.step()
            self.losses = {"total": loss.item(), **{k: v.item() for k, v in parts.items()}}
            # the released Table 2 score: the negated semantic loss of batch 1 (its text_loss)
            self.train_scores.append(-self.semantic_first.item()
                                     if settings.train_score == "first_batch"
                                     else -self.losses["semantic"] / settings.n_augs)
        self.optimize_seconds += time.perf_counter() - t
        return self.losses

    def final_colors(self) -> torch.Tensor:
        """final_colors="last_forward" (the released export): the colours of the last
        iteration's forward pass, computed before its optimiser step (T-1 steps taken, the
        progressive encoding's counter at T-1). "after_last_step": one more forward pass
        after the loop, the network after its last step, its encoding counter at T."""
        if self.settings.final_colors == "last_forward" and self.forward_colors is not None:
            return self.forward_colors
        self.net.set_step(self.settings.iterations, self.settings.iterations)
        with torch.no_grad():
            return self.mlp().detach()

    def evaluation_score(self, colors: torch.Tensor) -> float:
        """Mean over the scored categories of cos(mean embedding of its evaluation views, its
        prompt's embedding)."""
        scores = [self.run_env.clip_score(colors, frags, emb) for _, emb, frags in self.scored]
        return float(np.mean(scores))

    def color_change(self, final: torch.Tensor) -> float:
        """Mean absolute change (0-1 per channel) of the category's colours, ``final`` (n, 3)
        against its colours before the run."""
        return float((final[self.free_t].float() - self.initial.float()).abs().mean())

    def finish(self) -> tuple[torch.Tensor, CategoryReport]:
        """The target's final colours (n, 3) and its report."""
        checkpoint("the evaluation views")
        t = time.perf_counter()
        final = self.final_colors()
        self.optimize_seconds += time.perf_counter() - t
        score = self.evaluation_score(final)
        search, target = self.search, self.target
        views = search.views if search else None
        kept = tuple(KeptView(float(e), float(a), float(f), float(r))
                     for e, a, f, r in zip(views.elev, views.azim, views.fov, views.ratios)
                     ) if views is not None else ()
        train = float(np.mean(self.train_scores)) if self.train_scores else float("nan")
        change = self.color_change(final) if len(self.free) else 0.0
        report = CategoryReport(
            name=target.name, id=target.id, prompt=self.spec.label, vertices=int(len(self.free)),
            views_found=len(kept), view_candidates=search.candidates if search else 0,
            search_attempts=search.attempts if search else 0,
            ratio_bounds=tuple(round(b, 4) for b in search.bounds) if search else (),
            iterations=self.settings.iterations,
            preprocess_seconds=round(self.preprocess_seconds, 3),
            optimize_seconds=round(self.optimize_seconds, 3), final_losses=dict(self.losses),
            clip_score=score, clip_score_before=self.score_before, clip_score_eval=score,
            clip_score_train=train, views=kept,
            scored_categories=tuple(s.category.name for s in target.scored),
            color_change=change, unchanged=change < UNCHANGED_BELOW)
        return final.detach(), report

    def close(self) -> None:
        """Stop the background ray cast (if any)."""
        if self._executor is not None:
            for pending in self._pending:
                pending.cancel()
            self._executor.shutdown(wait=True)
            self._executor = None
            self._pending.clear()


def regularizer(settings: StylizeSettings, styled: torch.Tensor, initial: torch.Tensor,
                device: torch.device) -> torch.Tensor:
    if settings.regularization == "hsv":
        return hsv_loss(styled, initial, settings.hsv_weights,
                        shifted=settings.hsv_input == "shifted")
    if settings.regularization == "rgb":
        return rgb_loss(styled, initial, settings.rgb_weight)
    return torch.zeros((), device=device)
