"""Texel-space styling (color_space=texture) against vertex styling: seconds per iteration and
peak memory of one category's optimisation, each mode in its own process, on the textured room
of lasst.testing.synthetic_textures (2048² atlas over 1 m faces), its floor.

    python benchmarks/bench_texel.py --iterations 5 --json out.json

The model has ViT-B/32's shape with random weights (the cost does not depend on the values).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _child(clip_dir: str, mode: str, budget: int, iterations: int) -> None:
    import resource
    import time

    import numpy as np

    from lasst.clip import load_clip
    from lasst.optimize import CategoryRun, run_targets
    from lasst.prompts import resolve_prompts
    from lasst.scene.container import _assemble
    from lasst.scene.container import SurfaceTexture
    from lasst.session import RunSession, configure_threads
    from lasst.settings import StylizeSettings
    from lasst.testing.synthetic_textures import detailed_scan_room
    from lasst.texel_style import TexelCategoryRun
    import dataclasses
    import torch

    room = detailed_scan_room()
    scene = _assemble(room.vertices, room.faces, room.colors, room.labels, Path("room.glb"), [])
    scene = dataclasses.replace(scene, texture=SurfaceTexture(uv=room.uv, image=room.image))
    settings = StylizeSettings(iterations=iterations + 1, color_space=mode, texel_budget=budget,
                               score_views=2)
    configure_threads(settings)
    clip = load_clip(clip_dir, "cpu")
    session = RunSession(scene, settings, clip)
    specs = resolve_prompts({"floor": "wooden floor"}, scene.categories())
    target = run_targets(session, specs)[0]
    colors = torch.from_numpy(scene.colors.astype(np.float32))
    cls = TexelCategoryRun if mode == "texture" else CategoryRun
    t = time.perf_counter()
    run = cls(session, colors, target, 0, 1)
    setup = time.perf_counter() - t
    run.iteration(0)                        # warm-up
    t = time.perf_counter()
    for it in range(1, iterations + 1):
        run.iteration(it)
    per_it = (time.perf_counter() - t) / iterations
    t = time.perf_counter()
    final, _ = run.finish()
    if mode == "texture":
        run.apply_to(scene.texture.image)
    finish = time.perf_counter() - t
    run.close()
    styled = int(len(run.flat_t)) if mode == "texture" else int(len(target.free))
    print(json.dumps({"mode": mode, "texel_budget": budget if mode == "texture" else None,
                      "styled_points": styled, "setup_s": round(setup, 2),
                      "s_per_iteration": round(per_it, 3), "finish_s": round(finish, 2),
                      "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
                                            / 1024, 1)}))


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        _child(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--budgets", default="65536,262144")
    ap.add_argument("--json")
    args = ap.parse_args()
    from lasst.testing import save_vit_b32_sized_clip

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        clip_dir = str(save_vit_b32_sized_clip(Path(tmp) / "clip"))
        runs = [("vertex", 65536)] + [("texture", int(b)) for b in args.budgets.split(",")]
        for mode, budget in runs:
            out = subprocess.run([sys.executable, __file__, "--child", clip_dir, mode,
                                  str(budget), str(args.iterations)], capture_output=True,
                                 text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
            if out.returncode:
                raise SystemExit(out.stderr[-2000:])
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(rows[-1], flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": platform.processor() or
                                               platform.machine(), "runs": rows}, indent=2))


if __name__ == "__main__":
    main()
