"""The LASST optimisation: per category, a VCDN restyles only that category's vertices against
CLIP, seen through renders of the whole room from category-aware viewpoints.

`stylize` is the library entry point; `run_to_directory` also writes the four outputs
(`scene.obj`, `before.png`, `after.png`, `report.json`) atomically.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .categories import Category, resolve_category
from .clip import ClipAugment, ClipGuide
from .losses import forbidden_loss, hsv_loss, rgb_loss, semantic_loss
from .render import (Cameras, Fragments, RenderContext, face_labels, grid_image, interpolate,
                     rasterize)
from .scene import Scene, write_obj
from .settings import StylizeSettings
from .vcdn import VCDN, stylized_colors
from .views import (CategoryNotVisibleError, ViewSearch, jittered_lasst_cameras,
                    overview_cameras, search_lasst_views, text2mesh_cameras)

IMAGE_PREFIX = "image:"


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


@dataclass(frozen=True)
class PromptSpec:
    """One category to restyle: a text prompt or a style image."""

    category: Category
    text: str | None = None
    image: Path | None = None

    @property
    def label(self) -> str:
        return self.text if self.text is not None else f"{IMAGE_PREFIX}{self.image}"


@dataclass
class CategoryReport:
    name: str
    id: int
    prompt: str
    vertices: int
    views_found: int
    view_candidates: int
    search_rounds: int
    ratio_bounds: list[float]
    iterations: int
    preprocess_seconds: float
    optimize_seconds: float
    final_losses: dict[str, float]
    clip_score: float
    clip_score_before: float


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


def parse_prompts(prompts: dict[str, str], scene: Scene) -> list[PromptSpec]:
    """Resolve `{category: prompt}` against the scene; raise ValueError with a clear message for
    an unknown category, a category absent from the scene, an empty prompt or a missing image."""
    if not prompts:
        raise ValueError("no prompt given; use e.g. --prompt floor=\"wooden floor\"")
    present = scene.categories()
    specs: list[PromptSpec] = []
    seen: set[int] = set()
    for key, value in prompts.items():
        cat = resolve_category(key)
        if cat.id == 0:
            raise ValueError("category 'unlabelled' (0) cannot be given a prompt")
        if cat.id not in present:
            listing = ", ".join(f"{resolve_category(i).name} ({i}): {n} vertices"
                                for i, n in sorted(present.items(), key=lambda kv: -kv[1]))
            raise ValueError(f"category '{cat.name}' ({cat.id}) is not in this scene; present: "
                             f"{listing or 'none (every vertex is unlabelled)'}")
        if cat.id in seen:
            raise ValueError(f"category '{cat.name}' is given more than one prompt")
        seen.add(cat.id)
        text = (value or "").strip()
        if not text:
            raise ValueError(f"the prompt for '{cat.name}' is empty")
        if text.startswith(IMAGE_PREFIX):
            path = Path(text[len(IMAGE_PREFIX):]).expanduser()
            if not path.is_file():
                raise ValueError(f"style image for '{cat.name}' not found: {path}")
            specs.append(PromptSpec(cat, image=path))
        else:
            specs.append(PromptSpec(cat, text=text))
    return specs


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

    def __init__(self, scene: Scene, settings: StylizeSettings, clip: ClipGuide) -> None:
        self.scene = scene
        self.settings = settings
        self.clip = clip
        self.device = clip.device
        self.unit, self.centre, self.scale = normalize_vertices(scene.vertices)
        self.ctx = RenderContext(self.unit, scene.faces)
        self.face_label = face_labels(scene.faces, scene.labels)
        self.forbidden = (clip.encode_text(list(settings.forbidden)) if settings.forbidden
                          else None)
        self.augment = ClipAugment(clip, settings.crop_scale, settings.perspective_p,
                                   settings.perspective_distortion)
        self.background = torch.tensor(settings.background, dtype=torch.float32,
                                       device=self.device)

    def render(self, colors: torch.Tensor, fragments: Fragments) -> torch.Tensor:
        """(B, 3, H, W) renders of per-vertex `colors` (n, 3) through `fragments`."""
        return interpolate(colors, fragments, self.background).permute(0, 3, 1, 2)

    def target_embedding(self, spec: PromptSpec) -> torch.Tensor:
        if spec.image is not None:
            return self.clip.encode_style_image(spec.image)[0]
        return self.clip.encode_text([self.settings.text_template.format(spec.text)])[0]

    @torch.no_grad()
    def clip_score(self, colors: torch.Tensor, cams: Cameras, target: torch.Tensor) -> float:
        frags = rasterize(self.ctx, cams).to(self.device)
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


def stylize(scene: Scene, prompts: dict[str, str] | list[PromptSpec], settings: StylizeSettings,
            clip: ClipGuide, progress: Callable[[ProgressEvent], None] | None = None,
            should_cancel: Callable[[], bool] | None = None,
            log: Callable[[str], None] | None = None) -> StylizeResult:
    """Restyle each prompted category in turn; each starts from the mesh the previous left.

    Only the category's vertices change (all vertices with mask="none"); every other vertex
    keeps its colour exactly.
    """
    specs = prompts if isinstance(prompts, list) else parse_prompts(prompts, scene)
    if settings.threads:
        torch.set_num_threads(settings.threads)
    log = log or (lambda msg: None)
    session = _Session(scene, settings, clip)
    colors = torch.from_numpy(scene.colors.astype(np.float32)).to(session.device)
    reports = []
    for index, spec in enumerate(specs):
        colors, report = _stylize_category(session, colors, spec, index, len(specs), progress,
                                           should_cancel, log)
        reports.append(report)
    return StylizeResult(scene, colors.cpu().numpy().astype(np.float32), reports, settings,
                         clip.model_id, clip.precision, str(session.device),
                         list(scene.warnings))


def _stylize_category(session: _Session, colors: torch.Tensor, spec: PromptSpec, index: int,
                      count: int, progress, should_cancel, log
                      ) -> tuple[torch.Tensor, CategoryReport]:
    settings, clip, device = session.settings, session.clip, session.device
    t0 = time.perf_counter()
    rng, gen = _seeded(settings, index)
    cat = spec.category
    in_category = session.scene.labels == cat.id
    free = np.arange(len(in_category)) if settings.mask == "none" else np.flatnonzero(in_category)
    face_is_target = torch.from_numpy(session.face_label == cat.id)
    look = (session.unit[in_category].mean(axis=0) if settings.look_at == "category"
            else np.zeros(3))
    alone = None
    if settings.ratio_mode == "alone":
        alone = RenderContext(session.unit, session.scene.faces[face_is_target.numpy()])
    search: ViewSearch | None = None
    try:
        search = search_lasst_views(session.ctx, face_is_target, settings, rng, look, alone)
    except CategoryNotVisibleError as exc:
        if settings.sampling == "lasst":
            raise CategoryNotVisibleError(f"category '{cat.name}': {exc}") from None
        log(f"{cat.name}: {exc}; CLIP score uses Text2Mesh views")
    log(f"{cat.name}: {len(free)} vertices, "
        f"{len(search.views) if search else 0} views kept of {search.candidates if search else 0}")

    target = session.target_embedding(spec)
    free_t = torch.from_numpy(free).to(device)
    points = torch.from_numpy(session.unit[free].astype(np.float32)).to(device)
    initial = colors[free_t].clone()
    net = VCDN(settings.fourier_features, settings.fourier_sigma, settings.mlp_width,
               settings.mlp_depth, settings.progressive_encoding, generator=gen).to(device)
    optimizer = torch.optim.Adam(net.parameters(), lr=settings.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, settings.lr_step, settings.lr_gamma)

    score_rng = np.random.default_rng([settings.seed, index, 1])
    if search is not None:
        score_idx = np.arange(min(settings.score_views, len(search.views)))
        score_cams = search.views.cameras(score_idx, settings.fov, settings.image_size)
    else:
        score_cams = text2mesh_cameras(settings, score_rng)
    score_before = session.clip_score(colors, score_cams, target)
    t_pre = time.perf_counter() - t0

    t1 = time.perf_counter()
    losses: dict[str, float] = {}
    for it in range(settings.iterations):
        net.set_step(it, settings.iterations)
        cams = (jittered_lasst_cameras(search.views, settings, rng)
                if settings.sampling == "lasst" else text2mesh_cameras(settings, rng))
        frags = rasterize(session.ctx, cams).to(device)
        styled = stylized_colors(initial, net(points))
        full = colors.index_put((free_t,), styled)
        images = session.render(full, frags)
        batch = torch.cat([session.augment(images) for _ in range(settings.n_augs)])
        emb = clip.encode_images(batch, normalized=True).view(settings.n_augs, len(cams), -1)
        sem = sum(semantic_loss(emb[b], target) for b in range(settings.n_augs))
        loss = sem
        forb = torch.zeros((), device=device)
        if session.forbidden is not None:
            forb = sum(forbidden_loss(emb[b], session.forbidden, settings.forbidden_weight)
                       for b in range(settings.n_augs))
            loss = loss + forb
        reg = _regularizer(settings, styled, initial, device)
        loss = loss + reg
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        scheduler.step()
        losses = {"total": loss.item(), "semantic": sem.item(), "forbidden": forb.item(),
                  "regularization": reg.item()}
        if progress is not None:
            progress(ProgressEvent(index, count, cat.name, it + 1, settings.iterations,
                                   losses["total"]))
        if should_cancel is not None and should_cancel():
            raise Cancelled(f"cancelled during '{cat.name}' at iteration {it + 1}")
    with torch.no_grad():
        final = colors.index_put((free_t,), stylized_colors(initial, net(points)))
    t_opt = time.perf_counter() - t1
    score = session.clip_score(final, score_cams, target)
    report = CategoryReport(
        name=cat.name, id=cat.id, prompt=spec.label, vertices=int(len(free)),
        views_found=len(search.views) if search else 0,
        view_candidates=search.candidates if search else 0,
        search_rounds=search.rounds if search else 0,
        ratio_bounds=[round(b, 4) for b in search.bounds] if search else [],
        iterations=settings.iterations, preprocess_seconds=round(t_pre, 3),
        optimize_seconds=round(t_opt, 3), final_losses=losses, clip_score=score,
        clip_score_before=score_before)
    return final.detach(), report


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


def build_report(result: StylizeResult) -> dict:
    return {
        "categories": [asdict(c) for c in result.categories],
        "settings": result.settings.to_dict(),
        "model_id": result.model_id,
        "seed": result.settings.seed,
        "precision": result.precision,
        "device": result.device,
        "vertices": int(len(result.scene.vertices)),
        "faces": int(len(result.scene.faces)),
        "source": result.scene.source,
        "warnings": result.warnings,
        "versions": package_versions(),
    }


def render_overview(scene: Scene, colors: np.ndarray, size: int = 256) -> np.ndarray:
    """A 2x3 grid (uint8 HxWx3) of fixed whole-room views with the given vertex colours."""
    unit, _, _ = normalize_vertices(scene.vertices)
    ctx = RenderContext(unit, scene.faces)
    frags = rasterize(ctx, overview_cameras(size, math.pi / 3))
    images = interpolate(torch.from_numpy(colors.astype(np.float32)), frags, (0.1, 0.1, 0.1))
    return grid_image(images, columns=3)


def write_outputs(result: StylizeResult, directory: Path) -> dict:
    """Write the four outputs into `directory` (which must exist); returns the report."""
    from PIL import Image

    scene = result.scene
    write_obj(directory / "scene.obj", scene.vertices, scene.faces, result.colors)
    Image.fromarray(render_overview(scene, scene.colors)).save(directory / "before.png")
    Image.fromarray(render_overview(scene, result.colors)).save(directory / "after.png")
    report = build_report(result)
    (directory / "report.json").write_text(json.dumps(report, indent=2))
    return report


OUTPUT_FILES = ("scene.obj", "before.png", "after.png", "report.json")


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
    """Stylise and write the outputs; all-or-nothing.

    Everything is written into a temporary directory beside `out_dir`; only a finished result is
    moved into place (a rename when `out_dir` does not exist yet, else file by file with
    `report.json` last). On any exception nothing new appears in `out_dir`.
    """
    out_dir = Path(out_dir)
    specs = prompts if isinstance(prompts, list) else parse_prompts(prompts, scene)
    result = stylize(scene, specs, settings, clip, progress, should_cancel, log)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        report = write_outputs(result, tmp)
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
