"""The LASST run: per category (or once for the whole room with mask="none"), a VCDN restyles
the target's vertices against CLIP, seen through renders of the whole room.

`stylize` is the library entry point; `run_to_directory` also writes the four outputs
(`scene.obj`, `before.png`, `after.png`, `report.json`) atomically. The pieces live beside
it: prompts (`lasst.prompts`), the run environment (`lasst.session`), one target's
optimisation (`lasst.optimize`), the outputs (`lasst.outputs`) and the report
(`lasst.report`).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .clip import ClipGuide
from .compiling import pending as compile_pending
from .optimize import CategoryRun, RunTarget, run_targets
from .outputs import OUTPUT_FILES, write_outputs, write_textured_outputs
from .prompts import PromptSpec, resolve_prompts
from .report import CategoryReport, RunReport, SkippedCategory
from .result import StylizeResult
from .scene import Scene
from .scene.export import check_formats, write_result_files
from .cancel import Cancelled, cancel_checks, checkpoint
from .session import RunSession, configure_threads, normalize_vertices
from .settings import StylizeSettings
from .vcdn import mlp_uses_bf16
from .views import CategoryNotVisibleError

__all__ = ["stylize", "run_to_directory", "StylizeResult", "CategoryReport", "RunReport",
           "SkippedCategory", "CategoryNotVisibleError",
           "ProgressEvent", "PHASES", "Cancelled", "PromptSpec", "normalize_vertices"]


#: The phases of a run, in order; "searching views" and "optimising" come once per category
#: ("searching views" only with sampling="lasst"), "compiling" only when the process has not
#: compiled this run's kernels yet, "baking" only with bake_texture.
PHASES = ("loading", "compiling", "searching views", "optimising", "exporting", "baking")


@dataclass(frozen=True)
class ProgressEvent:
    """One report of a run. An iteration's event has phase "optimising", `iteration` >= 1 and
    the step's loss terms; the event that starts a phase has `iteration` 0 and `loss` NaN (a
    caller that counts iterations skips events with `iteration == 0`)."""

    category_index: int      # 0-based
    category_count: int
    category_name: str
    iteration: int           # 1-based, the step just finished; 0 when a phase starts
    iterations: int
    loss: float              # the total of the terms below
    phase: str = "optimising"
    semantic: float | None = None
    forbidden: float | None = None
    regularization: float | None = None

    @property
    def total(self) -> float:
        return self.loss

    @property
    def starts_phase(self) -> bool:
        return self.iteration == 0


def stylize(scene: Scene, prompts: dict[str, str] | list[PromptSpec], settings: StylizeSettings,
            clip: ClipGuide, progress: Callable[[ProgressEvent], None] | None = None,
            should_cancel: Callable[[], bool] | None = None,
            log: Callable[[str], None] | None = None) -> StylizeResult:
    """Restyle each prompted category. By default (category_mode="independent", the released
    code) every category is optimised from the input mesh, with its own random streams, and
    the results are combined at the end: a category's colours do not depend on which other
    categories the run styles. category_mode="in_turn" starts each category from the mesh the
    previous one left.

    Only the categories' vertices change; every other vertex keeps its colour exactly. With
    mask="none", one run with the prompts joined frees every vertex.

    `should_cancel` is checked in every phase (`lasst.cancel`: the view search's batches, each
    iteration, the evaluation views), several times a second; when True, `Cancelled` is raised.
    A category with fewer than `min_views` views is left unstyled and listed in
    `StylizeResult.skipped` (too_few_views="skip", the released code); the run fails with
    CategoryNotVisibleError only when every category is skipped, or at the first one under
    too_few_views="fail".
    """
    with cancel_checks(should_cancel):
        return _stylize(scene, prompts, settings, clip, progress, log)


def _stylize(scene: Scene, prompts: dict[str, str] | list[PromptSpec], settings: StylizeSettings,
             clip: ClipGuide, progress: Callable[[ProgressEvent], None] | None,
             log: Callable[[str], None] | None) -> StylizeResult:
    specs = prompts if isinstance(prompts, list) else resolve_prompts(
        prompts, scene.categories(), whole_room=settings.mask == "none")
    configure_threads(settings)
    log = log or (lambda msg: None)

    def phase(name: str, index: int = 0, count: int = 1, category: str = "") -> None:
        if progress is not None:
            progress(ProgressEvent(index, count, category, 0, settings.iterations, float("nan"),
                                   phase=name))

    phase("loading", 0, max(1, len(specs)) if settings.mask != "none" else 1)
    checkpoint("loading")
    if compile_pending(clip, settings, mlp_uses_bf16(settings, clip.device)):
        phase("compiling", 0, max(1, len(specs)))
    session = RunSession(scene, settings, clip, log)
    targets = run_targets(session, specs)
    colors = torch.from_numpy(scene.colors.astype(np.float32)).to(session.device)
    initial = colors
    in_turn = settings.category_mode == "in_turn"
    texture, run_class = None, CategoryRun
    if settings.color_space == "texture":
        from .texel_style import TexelCategoryRun, check_textured

        check_textured(scene)
        texture, run_class = scene.texture.image, TexelCategoryRun
    reports: list[CategoryReport] = []
    skipped: list[SkippedCategory] = []
    # search_bounds="carry_over": each category's search starts where the previous one's ended
    bounds = (settings.ratio_min, settings.ratio_max)
    for index, target in enumerate(targets):
        # categories run one after the other even when independent: on a CPU torch already
        # uses every core for one (docs/speed.md, "Independent categories")
        if settings.sampling == "lasst":
            phase("searching views", index, len(targets), target.name)
        try:
            run = run_class(session, colors if in_turn else initial, target, index,
                            len(targets), log, start_bounds=bounds)
        except CategoryNotVisibleError as exc:
            if exc.search is not None:
                bounds = exc.search.end_bounds
            if settings.too_few_views == "fail" or exc.search is None:
                raise
            skipped.append(_skipped(target, exc, settings))
            log(f"{target.name}: skipped, left unstyled: {exc}")
            continue
        if run.search is not None:
            bounds = run.search.end_bounds
        try:
            phase("optimising", index, len(targets), target.name)
            for it in range(settings.iterations):
                losses = run.iteration(it)
                if progress is not None:
                    progress(ProgressEvent(
                        index, len(targets), target.name, it + 1, settings.iterations,
                        losses["total"], semantic=losses.get("semantic"),
                        forbidden=losses.get("forbidden"),
                        regularization=losses.get("regularization")))
                checkpoint(f"'{target.name}' at iteration {it + 1}")
            final, report = run.finish()
            if texture is not None:
                texture = run.apply_to(texture)
            if in_turn:
                colors = final
            else:
                # the category's own vertices take its result; the others keep theirs
                free = torch.from_numpy(target.free).to(session.device)
                colors = colors.index_copy(0, free, final[free])
        finally:
            run.close()
        reports.append(report)
    if skipped and not reports:
        raise CategoryNotVisibleError("no category can be styled: " + "; ".join(
            s.reason for s in skipped))
    return StylizeResult(scene, colors.cpu().numpy().astype(np.float32), reports, settings,
                         clip.model_id, clip.precision, str(session.device),
                         list(scene.warnings),
                         "bfloat16" if mlp_uses_bf16(settings, session.device) else "float32",
                         skipped=skipped, texture=texture)


def _skipped(target: RunTarget, exc: CategoryNotVisibleError,
             settings: StylizeSettings) -> SkippedCategory:
    search = exc.search
    return SkippedCategory(
        name=target.name, id=target.id, prompt=target.spec.label, vertices=int(len(target.free)),
        views_found=len(search.views), min_views=settings.min_views,
        view_candidates=search.candidates, search_attempts=search.attempts,
        ratio_bounds=tuple(round(b, 4) for b in search.bounds), reason=str(exc))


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
                     log: Callable[[str], None] | None = None,
                     formats: tuple[str, ...] | list[str] | str = (),
                     bake_texture: bool = False) -> dict:
    """Stylise and write the outputs; all-or-nothing. Returns the report as written
    (`RunReport.to_json()`; `RunReport.from_json` turns it back into the typed report).

    Besides `OUTPUT_FILES`, `formats` ("glb", "ply") and `bake_texture` add the exports of
    `lasst.scene.export.write_result_files`, written inside the same temporary directory.

    Everything is written into a temporary directory beside `out_dir`; only a finished result is
    moved into place (a rename when `out_dir` does not exist yet, else file by file with
    `report.json` last). On any exception nothing new appears in `out_dir`.
    """
    out_dir = Path(out_dir)
    extra = check_formats(formats)  # refuse a bad format before the run, not after it
    specs = prompts if isinstance(prompts, list) else resolve_prompts(
        prompts, scene.categories(), whole_room=settings.mask == "none")
    with cancel_checks(should_cancel):
        return _run_to_directory(scene, specs, settings, clip, out_dir, extra, progress, log,
                                 bake_texture)


def _run_to_directory(scene: Scene, specs: list[PromptSpec], settings: StylizeSettings,
                      clip: ClipGuide, out_dir: Path, extra: list[str],
                      progress: Callable[[ProgressEvent], None] | None,
                      log: Callable[[str], None] | None, bake_texture: bool) -> dict:
    result = _stylize(scene, specs, settings, clip, progress, log)
    log = log or (lambda msg: None)
    count = len(result.categories) or 1

    def phase(name: str) -> None:
        if progress is not None:
            progress(ProgressEvent(count - 1, count, "", 0, settings.iterations, float("nan"),
                                   phase=name))

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        phase("exporting")
        checkpoint("exporting")
        report = write_outputs(result, tmp).to_json()
        checkpoint("exporting")
        formats_left = [f for f in extra if f != "obj"]
        extra_files = [p.name for p in write_result_files(
            tmp, result.scene, result.colors, formats_left)]
        # a textured scan also gets its styled texture, with the input texture's detail
        extra_files += [p.name for p in write_textured_outputs(result, tmp)]
        if bake_texture:
            checkpoint("baking")
            phase("baking")
            # the atlas and the bake take minutes on a real scan: say so before they start
            log(f"baking the colours into a texture ({len(result.scene.faces)} faces"
                f"{'' if result.scene.texture is not None else ', a new UV atlas first'}); "
                "this can take a few minutes")
            extra_files += [p.name for p in write_result_files(
                tmp, result.scene, result.colors, [], bake_texture=True)]
        checkpoint("exporting")
        _give_default_modes(tmp)
        if not out_dir.exists():
            os.rename(tmp, out_dir)
        else:
            # report.json last: a reader that sees it sees every file it describes
            for name in [*extra_files, *OUTPUT_FILES]:
                os.replace(tmp / name, out_dir / name)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return report
