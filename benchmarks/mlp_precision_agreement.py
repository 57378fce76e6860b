"""Is a bfloat16 VCDN harmless? Whole runs in float32 and bfloat16, compared with seed noise.

Stylises one synthetic room four times with the same CLIP: float32 VCDN (seed 0), bfloat16
VCDN (seed 0), float32 VCDN on one thread (seed 0: the same mathematics summed in another
order) and float32 VCDN (seed 1). The optimisation amplifies any rounding difference, so the
question is whether bfloat16's results lie further from float32's than float32's own do under
a change of summation order, and whether its losses and CLIP score stay within seed spread:

    python benchmarks/mlp_precision_agreement.py --json benchmarks/results/mlp-precision-agreement.json

Colour differences are in 8-bit steps (x255), over the styled category's vertices.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from lasst.atomic import write_json
from lasst.clip import load_clip
from lasst.pipeline import stylize
from lasst.prompts import resolve_prompts
from lasst.settings import StylizeSettings
from lasst.testing.synthetic import make_room

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_iteration import _model  # noqa: E402  (the same cached models as the benchmark)


def _difference(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    d = np.abs(a - b) * 255
    return {"mean_255": round(float(d.mean()), 3), "p99_255": round(float(np.quantile(d, 0.99)), 3),
            "max_255": round(float(d.max()), 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=150)
    parser.add_argument("--vertices", type=int, default=30000, help="synthetic room size")
    parser.add_argument("--category", default="floor")
    parser.add_argument("--prompt", default="wooden floor")
    parser.add_argument("--clip", default="vit-b32",
                        help="vit-b32 (random weights, ViT-B/32 shape), tiny, or a model dir/id")
    parser.add_argument("--json", default=None, metavar="OUT.json")
    args = parser.parse_args(argv)

    scene = make_room(target_vertices=args.vertices)
    model = _model(args.clip) if args.clip in ("vit-b32", "tiny") else args.clip
    clip = load_clip(model, "cpu")
    spec = resolve_prompts({args.category: args.prompt}, scene.categories())[0]
    mask = scene.labels == spec.category.id
    runs = {}
    plans = (("float32", 0, "float32", 0), ("bfloat16", 0, "bfloat16", 0),
             ("float32_1thread", 0, "float32", 1), ("float32_seed1", 1, "float32", 0))
    for name, seed, precision, threads in plans:
        settings = StylizeSettings(iterations=args.iterations, seed=seed, mlp_precision=precision,
                                   threads=threads)
        t = time.perf_counter()
        result = stylize(scene, [spec], settings, clip)
        report = result.categories[0]
        runs[name] = {"colors": result.colors, "seconds": round(time.perf_counter() - t, 1),
                      "final_losses": report.final_losses, "clip_score": report.clip_score,
                      "clip_score_before": report.clip_score_before}
        print(f"{name}: {runs[name]['seconds']} s, losses {report.final_losses}, "
              f"CLIP score {report.clip_score_before:.4f} -> {report.clip_score:.4f}")
    pick = {k: v["colors"][mask] for k, v in runs.items()}
    out = {
        "model": model, "clip_precision": clip.precision, "iterations": args.iterations,
        "vertices": int(len(scene.vertices)), "category_vertices": int(mask.sum()),
        "bfloat16_vs_float32": _difference(pick["bfloat16"], pick["float32"]),
        "one_thread_vs_two_float32": _difference(pick["float32_1thread"], pick["float32"]),
        "seed1_vs_seed0_float32": _difference(pick["float32_seed1"], pick["float32"]),
        "float32_vs_input": _difference(pick["float32"], scene.colors[mask]),
        "runs": {k: {kk: vv for kk, vv in v.items() if kk != "colors"} for k, v in runs.items()},
    }
    print(json.dumps({k: v for k, v in out.items() if k != "runs"}, indent=1))
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
