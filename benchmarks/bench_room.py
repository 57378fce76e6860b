"""Whole-room timing: a two-category ScanNet-sized room styled end to end, the GPU target's command.

The GPU target is a 2-category room x 700 iterations in at most 60 s on one CUDA GPU.
This runs exactly that through `lasst.pipeline.stylize` (the code behind `lasst stylize`) and
prints a table: model load, then per category the view search and set-up, the optimisation,
seconds per iteration, and the total against the target.

    python benchmarks/bench_room.py --device cuda --iterations 700 --json benchmarks/results/gpu-room.json

On a CPU it runs too (use fewer iterations); `--clip` takes a real model directory or hub id.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from lasst.atomic import write_json
from lasst.bench import cpu_name
from lasst.clip import load_clip
from lasst.pipeline import stylize
from lasst.prompts import resolve_prompts
from lasst.testing.synthetic import make_room

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_iteration import (_model, add_run_options,  # noqa: E402  (shared with that benchmark)
                             settings_from_options)

DEFAULT_PROMPTS = ("floor=wooden floor", "bed=bed with a red blanket")
TARGET_SECONDS = 60.0
TARGET_ITERATIONS = 700


def _device_name(device: torch.device) -> str:
    return torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name()


def format_room_table(result: dict) -> str:
    rows = [("stage", "seconds")]
    rows.append(("load CLIP", f"{result['load_s']:.2f}"))
    for cat in result["categories"]:
        per_it = cat["optimize_s"] / max(cat["iterations"], 1)
        rows.append((f"{cat['name']} ({cat['vertices']} vertices): view search + set-up",
                     f"{cat['preprocess_s']:.2f}"))
        rows.append((f"{cat['name']}: {cat['iterations']} iterations ({per_it * 1000:.1f} ms each)",
                     f"{cat['optimize_s']:.2f}"))
    rows.append(("styling, all categories (without the model load)", f"{result['stylize_s']:.2f}"))
    rows.append(("total", f"{result['total_s']:.2f}"))
    width = max(len(r[0]) for r in rows)
    lines = [f"{a:<{width}}  {b:>8}" for a, b in rows]
    lines.insert(1, "-" * (width + 10))
    judged = (result["device"].startswith("cuda") and len(result["categories"]) >= 2
              and all(c["iterations"] >= TARGET_ITERATIONS for c in result["categories"]))
    if judged:
        verdict = "within" if result["stylize_s"] <= TARGET_SECONDS else "over"
        lines.append(f"{result['device']} ({result['device_name']}): {verdict} the "
                     f"{TARGET_SECONDS:.0f} s target for styling")
    else:
        lines.append(f"{result['device']} ({result['device_name']}); the {TARGET_SECONDS:.0f} s "
                     f"target is for 2 categories x {TARGET_ITERATIONS} iterations on a CUDA GPU")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=700, help="iterations per category")
    parser.add_argument("--vertices", type=int, default=90000, help="synthetic room size")
    add_run_options(parser, ", ".join(DEFAULT_PROMPTS))
    args = parser.parse_args(argv)
    settings = settings_from_options(args)
    scene = make_room(target_vertices=args.vertices, second="bed")
    prompts = dict(p.split("=", 1) for p in (args.prompt or DEFAULT_PROMPTS))
    specs = resolve_prompts(prompts, scene.categories())
    model = _model(args.clip) if args.clip in ("vit-b32", "tiny") else args.clip

    t0 = time.perf_counter()
    clip = load_clip(model, settings.device, settings.precision)
    load_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    result = stylize(scene, specs, settings, clip, log=lambda m: print(m, file=sys.stderr))
    if clip.device.type == "cuda":
        torch.cuda.synchronize(clip.device)
    stylize_s = time.perf_counter() - t1
    out = {
        "device": str(clip.device), "device_name": _device_name(clip.device),
        "torch": torch.__version__, "threads": torch.get_num_threads(), "model": model,
        "precision": result.precision, "mlp_precision": result.mlp_precision,
        "vertices": int(len(scene.vertices)), "faces": int(len(scene.faces)),
        "load_s": load_s, "stylize_s": stylize_s, "total_s": time.perf_counter() - t0,
        "categories": [{"name": c.name, "vertices": c.vertices, "iterations": c.iterations,
                        "preprocess_s": c.preprocess_seconds, "optimize_s": c.optimize_seconds,
                        "clip_score_before": c.clip_score_before, "clip_score": c.clip_score}
                       for c in result.categories],
        "settings": settings.to_dict(),
    }
    print(format_room_table(out))
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
