"""Independent categories on one machine: one after the other (one process, every core) or at
the same time (one process per category, the cores shared out), on the same scene, model,
prompts and seed. Prints and optionally writes the wall times of both, interleaved.

    python benchmarks/bench_categories.py --iterations 4 --repeats 2 --json out.json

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
import time
from pathlib import Path

PROMPTS = {"floor": "wooden floor", "sofa": "leather sofa"}
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))          # this checkout's lasst, in this process and its children


def _one(clip_dir: str, categories: list[str], iterations: int, threads: int) -> None:
    from lasst.clip import load_clip
    from lasst.pipeline import stylize
    from lasst.settings import StylizeSettings
    from lasst.testing.synthetic import make_room

    settings = StylizeSettings(iterations=iterations, threads=threads, score_views=2,
                               ratio_min=0.02)
    clip = load_clip(clip_dir, "cpu")
    stylize(make_room(seed=0), {c: PROMPTS[c] for c in categories}, settings, clip)


def _run(clip_dir: str, groups: list[list[str]], iterations: int, threads: int) -> float:
    t = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, __file__, "--child", clip_dir, ",".join(g),
                               str(iterations), str(threads)],
                              env={**os.environ, "PYTHONPATH": str(ROOT)}) for g in groups]
    if any(p.wait() for p in procs):
        raise SystemExit("a benchmark process failed")
    return time.perf_counter() - t


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        _, _, clip_dir, cats, iterations, threads = sys.argv
        _one(clip_dir, cats.split(","), int(iterations), int(threads))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json")
    args = ap.parse_args()
    from lasst.session import physical_cores
    from lasst.testing import save_clip_sized

    cores = physical_cores()
    clip_dir = str(save_clip_sized(Path(tempfile.mkdtemp()), hidden=768, layers=12, heads=12,
                                   text_hidden=64, text_layers=1, text_heads=2,
                                   projection_dim=512))
    cats = list(PROMPTS)
    times: dict[str, list[float]] = {"one_after_the_other": [], "at_the_same_time": []}
    for _ in range(args.repeats):          # interleaved, so drifting load hits both alike
        times["one_after_the_other"].append(_run(clip_dir, [cats], args.iterations, cores))
        times["at_the_same_time"].append(_run(clip_dir, [[c] for c in cats], args.iterations,
                                              max(1, cores // len(cats))))
    out = {"cpu": platform.processor() or platform.machine(), "cores": cores,
           "load_average_before": os.getloadavg(), "iterations": args.iterations,
           "categories": cats, "seconds": times}
    print(json.dumps(out, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
