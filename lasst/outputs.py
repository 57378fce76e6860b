"""What a run leaves behind: `scene.obj`, `before.png`, `after.png` and `report.json`."""

from __future__ import annotations

import json
import math
import platform
from pathlib import Path
import numpy as np
import torch

from .output_files import AFTER_IMAGE, BEFORE_IMAGE, MESH_FILE
from .output_files import OUTPUT_FILES  # noqa: F401  (lasst.pipeline re-exports it)
from .render import RenderContext, grid_image, interpolate, rasterize_hits
from .report import REPORT_FILE, RunReport
from .result import StylizeResult
from .scene import Scene, write_obj
from .session import normalize_vertices
from .views import overview_cameras

def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("lasst", "torch", "transformers", "kornia", "embreex", "trimesh", "numpy",
                 "plyfile"):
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
        versions=package_versions(), labels_predicted=result.scene.label_provenance,
        skipped=tuple(result.skipped))


def render_overview(scene: Scene, colors: np.ndarray, size: int = 256,
                    cull_back_faces: bool = True, cull_rule: str = "face") -> np.ndarray:
    """A 2x3 grid (uint8 HxWx3) of fixed whole-room views with the given vertex colours."""
    unit, _, _ = normalize_vertices(scene.vertices)
    ctx = RenderContext(unit, scene.faces, cull_back_faces, cull_rule)
    frags = rasterize_hits(ctx, overview_cameras(size, math.pi / 3))
    images = interpolate(torch.from_numpy(colors.astype(np.float32)), frags, (0.1, 0.1, 0.1))
    return grid_image(images, columns=3)


def write_outputs(result: StylizeResult, directory: Path) -> RunReport:
    """Write the four outputs into `directory` (which must exist); returns the report."""
    from PIL import Image

    scene, cull, rule = result.scene, result.settings.cull_back_faces, result.settings.cull_rule
    # in the input file's own frame (a y-up scan was turned to z-up only for the run)
    write_obj(directory / MESH_FILE, scene.input_vertices(), scene.faces, result.colors)
    for name, colors in ((BEFORE_IMAGE, scene.colors), (AFTER_IMAGE, result.colors)):
        Image.fromarray(render_overview(scene, colors, cull_back_faces=cull,
                                        cull_rule=rule)).save(directory / name)
    report = build_report(result)
    (directory / REPORT_FILE).write_text(json.dumps(report.to_json(), indent=2))
    return report


def styled_texture(result: StylizeResult) -> np.ndarray | None:
    """The styled texture of a run on a textured scan (uint8, the input texture's size), None
    for a scan without UVs: the texture styled in texel space (``color_space="texture"``), or
    else the input texture plus the vertices' colour change (``lasst.scene.texel``)."""
    from .scene.texel import residual_texture

    scene = result.scene
    if scene.texture is None:
        return None
    if result.texture is not None:
        return result.texture
    return residual_texture(scene.texture.uv, scene.faces, scene.texture.image, scene.colors,
                            result.colors)


def write_textured_outputs(result: StylizeResult, directory: Path) -> list[Path]:
    """``styled_texture.glb`` and ``styled_texture.obj`` (+ ``.mtl``, ``.png``) for a textured
    scan, on its own UVs at its texture's resolution; nothing for a scan without UVs."""
    from .scene.texel import write_textured_outputs as write

    image = styled_texture(result)
    return [] if image is None else write(directory, result.scene, image)
