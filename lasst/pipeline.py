"""The LASST optimisation: per category, a VCDN restyles only that category's vertices against
CLIP, seen through renders of the whole room from category-aware viewpoints.

`stylize` is the library entry point; `run_to_directory` also writes the four outputs
(`scene.obj`, `before.png`, `after.png`, `report.json`) atomically.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import shutil
import tempfile
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .clip import ClipAugment, ClipGuide, bf16_is_fast
from .losses import forbidden_loss, hsv_loss, rgb_loss, semantic_loss
from .prompts import PromptSpec, resolve_prompts
from .render import (Cameras, Fragments, HitFragments, RenderContext, face_labels, grid_image,
                     interpolate, rasterize_hits)
from .report import REPORT_FILE, CategoryReport, RunReport
from .scene import Scene, write_obj
from .settings import StylizeSettings
from .vcdn import VCDN, stylized_colors
from .views import (CategoryNotVisibleError, ViewSearch, jittered_lasst_cameras,
                    overview_cameras, search_lasst_views, text2mesh_cameras)

class Cancelled(Exception):
    """Raised inside `stylize` when `should_cancel()` returned True."""


@dataclass(frozen=True)
class ProgressEvent:
    category_index: int      # 0-based
    category_count: int
    category_name: str
    iteration: int           # 1-based, the step just finished
    iterations: int
    loss: float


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


def normalize_vertices(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Working copy in the unit ball: (v - mean) / max distance. Returns (unit, centre, scale)."""
    centre = vertices.mean(axis=0)
    scale = float(np.linalg.norm(vertices - centre, axis=1).max())
    if not math.isfinite(scale) or scale <= 0:
        raise ValueError("the mesh is degenerate: all vertices coincide")
    return (vertices - centre) / scale, centre, scale


class _Session:
    """State shared by every category of one run: the render context and encoded forbidden
    prompts."""

    def __init__(self, scene: Scene, settings: StylizeSettings, clip: ClipGuide,
                 reference: bool = False) -> None:
        self.scene = scene
        self.settings = settings
        self.clip = clip
        self.device = clip.device
        self.unit, self.centre, self.scale = normalize_vertices(scene.vertices)
        self.ctx = RenderContext(self.unit, scene.faces)
        self.face_label = face_labels(scene.faces, scene.labels)
        self.forbidden = (clip.encode_text(list(settings.forbidden)) if settings.forbidden
                          else None)
        self.reference = reference
        self.augment = ClipAugment(clip, settings.crop_scale, settings.perspective_p,
                                   settings.perspective_distortion, fused=not reference)
        self.background = torch.tensor(settings.background, dtype=torch.float32,
                                       device=self.device)

    def render(self, colors: torch.Tensor, fragments: Fragments | HitFragments) -> torch.Tensor:
        """(B, 3, H, W) renders of per-vertex `colors` (n, 3) through `fragments`."""
        return interpolate(colors, fragments, self.background).permute(0, 3, 1, 2)

    def target_embedding(self, spec: PromptSpec) -> torch.Tensor:
        if spec.image is not None:
            return self.clip.encode_style_image(spec.image)[0]
        return self.clip.encode_text([self.settings.text_template.format(spec.text)])[0]

    @torch.no_grad()
    def clip_score(self, colors: torch.Tensor, cams: Cameras, target: torch.Tensor) -> float:
        frags = rasterize_hits(self.ctx, cams).to(self.device)
        emb = self.clip.encode_images(self.render(colors, frags))
        return float(torch.nn.functional.cosine_similarity(emb.mean(0), target, dim=0))


def _seeded(settings: StylizeSettings, index: int) -> tuple[np.random.Generator, torch.Generator]:
    """The one place a run's randomness comes from: per category, a numpy generator for views
    and a torch generator for the network; torch's global generator (kornia's augmentations)
    is reseeded too."""
    seed = [settings.seed, index]
    torch.manual_seed(settings.seed * 1009 + index)
    return (np.random.default_rng(seed),
            torch.Generator().manual_seed(settings.seed * 7919 + index))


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


def stylize(scene: Scene, prompts: dict[str, str] | list[PromptSpec], settings: StylizeSettings,
            clip: ClipGuide, progress: Callable[[ProgressEvent], None] | None = None,
            should_cancel: Callable[[], bool] | None = None,
            log: Callable[[str], None] | None = None) -> StylizeResult:
    """Restyle each prompted category in turn; each starts from the mesh the previous left.

    Only the category's vertices change (all vertices with mask="none"); every other vertex
    keeps its colour exactly.
    """
    specs = prompts if isinstance(prompts, list) else resolve_prompts(prompts, scene.categories())
    configure_threads(settings)
    log = log or (lambda msg: None)
    session = _Session(scene, settings, clip)
    colors = torch.from_numpy(scene.colors.astype(np.float32)).to(session.device)
    reports = []
    for index, spec in enumerate(specs):
        run = CategoryRun(session, colors, spec, index, len(specs), log)
        try:
            for it in range(settings.iterations):
                losses = run.iteration(it)
                if progress is not None:
                    progress(ProgressEvent(index, len(specs), spec.category.name, it + 1,
                                           settings.iterations, losses["total"]))
                if should_cancel is not None and should_cancel():
                    raise Cancelled(f"cancelled during '{spec.category.name}' at iteration "
                                    f"{it + 1}")
            colors, report = run.finish()
        finally:
            run.close()
        reports.append(report)
    return StylizeResult(scene, colors.cpu().numpy().astype(np.float32), reports, settings,
                         clip.model_id, clip.precision, str(session.device),
                         list(scene.warnings),
                         "bfloat16" if _mlp_bf16(settings, session.device, False) else "float32")


class StageTimer:
    """Accumulates wall time per named stage of one iteration (`lasst bench`). On CUDA it
    synchronises at each stage boundary so the time lands in the stage that spent it."""

    STAGES = ("render", "mlp", "augment", "clip", "loss")

    def __init__(self, device: torch.device) -> None:
        self.sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        self.seconds: dict[str, float] = {k: 0.0 for k in self.STAGES}

    def reset(self) -> None:
        self.seconds = {k: 0.0 for k in self.STAGES}

    @contextlib.contextmanager
    def __call__(self, stage: str):
        self.sync()
        t = time.perf_counter()
        try:
            yield
        finally:
            self.sync()
            self.seconds[stage] += time.perf_counter() - t


def _no_timer(stage: str):
    return contextlib.nullcontext()


def _leaf(x: torch.Tensor) -> torch.Tensor:
    return x.detach().requires_grad_(True)


class CategoryRun:
    """One category's optimisation, as small stages that `stylize` and `lasst bench` share.

    An iteration runs the forward stages with a detached leaf between each (MLP -> render ->
    augment -> CLIP -> loss) and then the backward passes stage by stage in reverse: the same
    gradients as one `loss.backward()` (the chain rule, applied explicitly), but each stage's
    forward and backward time can be measured where it is spent.

    `reference=True` is the released code's compute pattern, for benchmarks only: the MLP (with
    its unused displacement head) on every vertex and masked afterwards, Fourier features
    recomputed every step, views ray-cast in the loop, kornia's augmentation modules, the two
    augmentation batches in two CLIP calls; the caller supplies a float32 CLIP with trainable
    weights. The function optimised is the same.
    """

    def __init__(self, session: _Session, colors: torch.Tensor, spec: PromptSpec, index: int,
                 count: int, log: Callable[[str], None] | None = None) -> None:
        log = log or (lambda msg: None)
        settings, clip, device = session.settings, session.clip, session.device
        self.session, self.settings, self.clip, self.device = session, settings, clip, device
        self.spec, self.index, self.count = spec, index, count
        self.reference = session.reference
        self.colors = colors
        t0 = time.perf_counter()
        self.rng, gen = _seeded(settings, index)
        cat = spec.category
        in_category = session.scene.labels == cat.id
        free = (np.arange(len(in_category)) if settings.mask == "none"
                else np.flatnonzero(in_category))
        self.free = free
        face_is_target = torch.from_numpy(session.face_label == cat.id)
        look = (session.unit[in_category].mean(axis=0) if settings.look_at == "category"
                else np.zeros(3))
        alone = None
        if settings.ratio_mode == "alone":
            alone = RenderContext(session.unit, session.scene.faces[face_is_target.numpy()])
        self.search: ViewSearch | None = None
        try:
            self.search = search_lasst_views(session.ctx, face_is_target, settings, self.rng,
                                             look, alone)
        except CategoryNotVisibleError as exc:
            if settings.sampling == "lasst":
                raise CategoryNotVisibleError(f"category '{cat.name}': {exc}") from None
            log(f"{cat.name}: {exc}; CLIP score uses Text2Mesh views")
        search = self.search
        log(f"{cat.name}: {len(free)} vertices, {len(search.views) if search else 0} views kept "
            f"of {search.candidates if search else 0}")

        self.target = session.target_embedding(spec)
        self.free_t = torch.from_numpy(free).to(device)
        self.initial = colors[self.free_t].clone()
        self.net = VCDN(settings.fourier_features, settings.fourier_sigma, settings.mlp_width,
                        settings.mlp_depth, settings.progressive_encoding, generator=gen,
                        displacement_head=self.reference).to(device)
        self.mlp_bf16 = _mlp_bf16(settings, device, self.reference)
        if self.reference:
            self.points = torch.from_numpy(session.unit.astype(np.float32)).to(device)
            mask = np.zeros(len(in_category), dtype=bool)
            mask[free] = True
            self.mask = torch.from_numpy(mask).to(device).unsqueeze(1)
            self.encoded = None
        else:
            points = torch.from_numpy(session.unit[free].astype(np.float32)).to(device)
            with torch.no_grad():
                self.encoded = self.net.encode(points)
            if self.mlp_bf16:
                self.encoded = self.encoded.to(torch.bfloat16)
        params = [p for n, p in self.net.named_parameters() if not n.startswith("displacement")]
        self.optimizer = torch.optim.Adam(params, lr=settings.lr)
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, settings.lr_step,
                                                         settings.lr_gamma)

        score_rng = np.random.default_rng([settings.seed, index, 1])
        if search is not None:
            score_idx = np.arange(min(settings.score_views, len(search.views)))
            self.score_cams = search.views.cameras(score_idx, settings.fov, settings.image_size)
        else:
            self.score_cams = text2mesh_cameras(settings, score_rng)
        self.score_before = session.clip_score(colors, self.score_cams, self.target)

        self.pool: HitFragments | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._pending: Future | None = None
        if settings.view_pool and not self.reference:
            self.pool = self._build_pool(settings.view_pool)
        elif settings.render_ahead and not self.reference:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lasst-raycast")
        self.preprocess_seconds = time.perf_counter() - t0
        self.optimize_seconds = 0.0
        self.losses: dict[str, float] = {}

    # -- stages --------------------------------------------------------------------------------
    def draw_cameras(self) -> Cameras:
        """This iteration's views (the only use of the category's view generator in the loop)."""
        if self.settings.sampling == "lasst":
            return jittered_lasst_cameras(self.search.views, self.settings, self.rng)
        return text2mesh_cameras(self.settings, self.rng)

    def _build_pool(self, size: int) -> HitFragments:
        chunks, drawn = [], 0
        while drawn < size:
            cams = self.draw_cameras()
            cams = cams[: size - drawn]
            chunks.append(rasterize_hits(self.session.ctx, cams))
            drawn += len(cams)
        return HitFragments.concat(chunks)

    def fragments(self, it: int) -> HitFragments:
        """Fragments of iteration `it`'s views: from the pool, from the ray cast started during
        the previous iteration, or cast now."""
        if self.pool is not None:
            pick = self.rng.choice(len(self.pool), size=self.settings.n_views, replace=False)
            return self.pool.select(pick).to(self.device, non_blocking=True)
        if self._executor is None:
            return rasterize_hits(self.session.ctx, self.draw_cameras()).to(self.device)
        if self._pending is None:
            self._pending = self._executor.submit(rasterize_hits, self.session.ctx,
                                                  self.draw_cameras())
        frags = self._pending.result()
        self._pending = None
        if it + 1 < self.settings.iterations:
            self._pending = self._executor.submit(rasterize_hits, self.session.ctx,
                                                  self.draw_cameras())
        return frags.to(self.device)

    def mlp(self) -> torch.Tensor:
        """All vertex colours (n, 3) with this category's stylised by the network."""
        if self.reference:
            residual, _displacement = self.net.forward_encoded(self.net.encode(self.points),
                                                               with_displacement=True)
            styled = stylized_colors(self.colors, residual)
            return torch.where(self.mask, styled, self.colors)
        with self._mlp_precision():
            residual = self.net.forward_encoded(self.encoded)
        return self.colors.index_put((self.free_t,), stylized_colors(self.initial,
                                                                    residual.float()))

    def _mlp_precision(self):
        return (torch.autocast(self.device.type, dtype=torch.bfloat16) if self.mlp_bf16
                else contextlib.nullcontext())

    def augment(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The augmentation batches: one concatenated batch (one CLIP call) or, in the
        reference pattern, one per augmentation."""
        batches = [self.session.augment(images) for _ in range(self.settings.n_augs)]
        return batches if self.reference else [torch.cat(batches)]

    def loss(self, embeddings: torch.Tensor, full: torch.Tensor
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        settings = self.settings
        emb = embeddings.view(settings.n_augs, settings.n_views, -1)
        sem = sum(semantic_loss(emb[b], self.target) for b in range(settings.n_augs))
        loss = sem
        forb = torch.zeros((), device=self.device)
        if self.session.forbidden is not None:
            forb = sum(forbidden_loss(emb[b], self.session.forbidden, settings.forbidden_weight)
                       for b in range(settings.n_augs))
            loss = loss + forb
        reg = _regularizer(settings, full[self.free_t], self.initial, self.device)
        loss = loss + reg
        return loss, {"semantic": sem, "forbidden": forb, "regularization": reg}

    def iteration(self, it: int, timer=None) -> dict[str, float]:
        """One optimisation step; returns its losses. `timer(stage)` (a `StageTimer`) is
        entered around every piece of work."""
        timer = timer or _no_timer
        t = time.perf_counter()
        settings = self.settings
        self.net.set_step(it, settings.iterations)
        with timer("render"):
            frags = self.fragments(it)
        with timer("mlp"):
            full = self.mlp()
        full_in = _leaf(full)
        with timer("render"):
            images = self.session.render(full_in, frags)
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
        self.optimize_seconds += time.perf_counter() - t
        return self.losses

    def final_colors(self) -> torch.Tensor:
        with torch.no_grad():
            if self.reference:
                return self.mlp().detach()
            with self._mlp_precision():
                residual = self.net.forward_encoded(self.encoded)
            return self.colors.index_put((self.free_t,),
                                         stylized_colors(self.initial, residual.float()))

    def finish(self) -> tuple[torch.Tensor, CategoryReport]:
        """The category's final colours (n, 3) and its report."""
        t = time.perf_counter()
        final = self.final_colors()
        self.optimize_seconds += time.perf_counter() - t
        score = self.session.clip_score(final, self.score_cams, self.target)
        search, cat = self.search, self.spec.category
        report = CategoryReport(
            name=cat.name, id=cat.id, prompt=self.spec.label, vertices=int(len(self.free)),
            views_found=len(search.views) if search else 0,
            view_candidates=search.candidates if search else 0,
            search_rounds=search.rounds if search else 0,
            ratio_bounds=tuple(round(b, 4) for b in search.bounds) if search else (),
            iterations=self.settings.iterations,
            preprocess_seconds=round(self.preprocess_seconds, 3),
            optimize_seconds=round(self.optimize_seconds, 3), final_losses=dict(self.losses),
            clip_score=score, clip_score_before=self.score_before)
        return final.detach(), report

    def close(self) -> None:
        """Stop the background ray cast (if any)."""
        if self._executor is not None:
            if self._pending is not None:
                self._pending.cancel()
            self._executor.shutdown(wait=True)
            self._executor = None
            self._pending = None


def _mlp_bf16(settings: StylizeSettings, device: torch.device, reference: bool) -> bool:
    if reference or settings.mlp_precision == "float32":
        return False
    return settings.mlp_precision == "bfloat16" or bf16_is_fast(device)


def _regularizer(settings: StylizeSettings, styled: torch.Tensor, initial: torch.Tensor,
                 device: torch.device) -> torch.Tensor:
    if settings.regularization == "hsv":
        return hsv_loss(styled, initial, settings.hsv_weights)
    if settings.regularization == "rgb":
        return rgb_loss(styled, initial, settings.rgb_weight)
    return torch.zeros((), device=device)


# --- outputs -----------------------------------------------------------------------------------

def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("lasst", "torch", "transformers", "kornia", "open3d", "numpy", "plyfile"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def build_report(result: StylizeResult) -> RunReport:
    return RunReport(
        categories=tuple(result.categories), settings=result.settings, model_id=result.model_id,
        seed=result.settings.seed, precision=result.precision,
        mlp_precision=result.mlp_precision, device=result.device,
        vertices=int(len(result.scene.vertices)), faces=int(len(result.scene.faces)),
        source=result.scene.source, warnings=tuple(result.warnings),
        versions=package_versions())


def render_overview(scene: Scene, colors: np.ndarray, size: int = 256) -> np.ndarray:
    """A 2x3 grid (uint8 HxWx3) of fixed whole-room views with the given vertex colours."""
    unit, _, _ = normalize_vertices(scene.vertices)
    ctx = RenderContext(unit, scene.faces)
    frags = rasterize_hits(ctx, overview_cameras(size, math.pi / 3))
    images = interpolate(torch.from_numpy(colors.astype(np.float32)), frags, (0.1, 0.1, 0.1))
    return grid_image(images, columns=3)


def write_outputs(result: StylizeResult, directory: Path) -> RunReport:
    """Write the four outputs into `directory` (which must exist); returns the report."""
    from PIL import Image

    scene = result.scene
    write_obj(directory / "scene.obj", scene.vertices, scene.faces, result.colors)
    Image.fromarray(render_overview(scene, scene.colors)).save(directory / "before.png")
    Image.fromarray(render_overview(scene, result.colors)).save(directory / "after.png")
    report = build_report(result)
    (directory / REPORT_FILE).write_text(json.dumps(report.to_json(), indent=2))
    return report


OUTPUT_FILES = ("scene.obj", "before.png", "after.png", REPORT_FILE)


def _give_default_modes(directory: Path) -> None:
    """Temporary files are private (0600/0700); give results the modes of ordinary files."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(directory, 0o777 & ~umask)
    for name in OUTPUT_FILES:
        os.chmod(directory / name, 0o666 & ~umask)


def run_to_directory(scene: Scene, prompts: dict[str, str] | list[PromptSpec],
                     settings: StylizeSettings, clip: ClipGuide, out_dir: str | Path,
                     progress: Callable[[ProgressEvent], None] | None = None,
                     should_cancel: Callable[[], bool] | None = None,
                     log: Callable[[str], None] | None = None) -> dict:
    """Stylise and write the outputs; all-or-nothing. Returns the report as written
    (`RunReport.to_json()`; `RunReport.from_json` turns it back into the typed report).

    Everything is written into a temporary directory beside `out_dir`; only a finished result is
    moved into place (a rename when `out_dir` does not exist yet, else file by file with
    `report.json` last). On any exception nothing new appears in `out_dir`.
    """
    out_dir = Path(out_dir)
    specs = prompts if isinstance(prompts, list) else resolve_prompts(prompts, scene.categories())
    result = stylize(scene, specs, settings, clip, progress, should_cancel, log)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        report = write_outputs(result, tmp).to_json()
        _give_default_modes(tmp)
        if not out_dir.exists():
            os.rename(tmp, out_dir)
        else:
            for name in OUTPUT_FILES:
                os.replace(tmp / name, out_dir / name)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return report
