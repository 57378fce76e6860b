"""Where an iteration's CPU time goes: the fast path's stages timed in CPU seconds of the
main thread (torch on one thread, so nothing waits for another thread that the system has
preempted), the background ray cast as the rest of the process's CPU time, against the CLIP
floor in CPU seconds (the tower's FLOPs at one thread's measured bf16 rate); optionally one
iteration under torch.profiler.

CPU time is what a shared machine disturbs least: other processes' load slows the wall clock
of every stage, but barely the CPU seconds a stage needs.

    python benchmarks/profile_iteration.py --compile off --iterations 7 --profile
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lasst.atomic import write_json
from lasst.bench import cpu_name, matmul_cpu_gflops, vcdn_flops
from lasst.clip import clip_image_flops, load_clip
from lasst.optimize import CategoryRun, run_targets
from lasst.prompts import resolve_prompts
from lasst.run_env import RunEnv, configure_threads
from lasst.scene import load_scene
from lasst.settings import StylizeSettings
from lasst.testing import save_vit_b32_sized_clip

SCAN = Path(__file__).resolve().parents[2] / "shared/scans/scene0470_00/scene0470_00_vh_clean_2.ply"


class CpuTimer:
    """CPU seconds of the calling thread per stage (the StageTimer protocol)."""

    STAGES = ("render", "mlp", "augment", "clip", "loss")

    def __init__(self) -> None:
        self.seconds = {k: 0.0 for k in self.STAGES}

    def reset(self) -> None:
        self.seconds = {k: 0.0 for k in self.STAGES}

    @contextlib.contextmanager
    def __call__(self, stage: str):
        start = time.thread_time()
        try:
            yield
        finally:
            self.seconds[stage] += time.thread_time() - start


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scan", default=str(SCAN))
    p.add_argument("--category", default="floor")
    p.add_argument("--clip", default="vit-b32", help="vit-b32 (random, ViT-B/32-shaped) or a "
                   "model directory")
    p.add_argument("--compile", default="off", choices=("auto", "on", "off"))
    p.add_argument("--iterations", type=int, default=7)
    p.add_argument("--profile", action="store_true", help="print one iteration's torch.profiler "
                   "table")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.clip == "vit-b32":
        directory = Path.home() / ".cache" / "lasst" / "bench" / "vitb32"
        if not (directory / "config.json").is_file():
            save_vit_b32_sized_clip(directory)
        args.clip = str(directory)
    scene = load_scene(args.scan)
    specs = resolve_prompts({args.category: f"wooden {args.category}"}, scene.categories())
    settings = StylizeSettings(compile=args.compile, threads=1,
                               iterations=args.iterations + 2)
    configure_threads(settings)
    guide = load_clip(args.clip, "cpu", "auto")
    run_env = RunEnv(scene, settings, guide, print)
    target = run_targets(run_env, specs)[0]
    run = CategoryRun(run_env, torch.from_numpy(scene.colors), target, 0, 1, print)
    timer = CpuTimer()
    rows = []
    try:
        for it in range(args.iterations):
            timer.reset()
            main_start, proc_start = time.thread_time(), time.process_time()
            run.iteration(it, timer)
            rows.append((time.thread_time() - main_start, time.process_time() - proc_start,
                         dict(timer.seconds)))
        rows = rows[1:]            # the first iteration builds kernels
        rate = matmul_cpu_gflops(torch.bfloat16 if guide.precision == "bfloat16"
                                 else torch.float32)
        floor = clip_image_flops(guide, settings.n_views * settings.n_augs) / (rate * 1e9)
        vfloor = vcdn_flops(settings, len(target.free)) / (rate * 1e9)
        main_s = statistics.median(r[0] for r in rows)
        proc_s = statistics.median(r[1] for r in rows)
        stages = {k: statistics.median(r[2][k] for r in rows) for k in CpuTimer.STAGES}
        stages["raycast_thread"] = proc_s - main_s
        result = {"machine": cpu_name(), "torch": torch.__version__, "threads": 1,
                  "kernels": run_env.kernels.mode, "category": target.name,
                  "vertices": int(len(target.free)), "cpu_gflops_per_thread": rate,
                  "clip_floor_cpu_s": floor, "vcdn_floor_cpu_s": vfloor,
                  "main_thread_cpu_s": main_s, "process_cpu_s": proc_s,
                  "stage_cpu_s": stages, "process_over_clip_floor": proc_s / floor,
                  "clip_over_clip_floor": stages["clip"] / floor,
                  "mlp_over_vcdn_floor": stages["mlp"] / vfloor}
        print(f"kernels {run_env.kernels.mode}; CPU s per iteration: main thread {main_s:.3f}, "
              f"process {proc_s:.3f}; " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()))
        print(f"CLIP floor {floor:.3f} CPU s ({rate:.0f} GFLOP per CPU s); process "
              f"{proc_s / floor:.2f}x, CLIP stage {stages['clip'] / floor:.2f}x its floor; VCDN "
              f"floor {vfloor:.3f} CPU s, VCDN stage {stages['mlp'] / vfloor:.2f}x")
        if args.profile:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU]) as prof:
                run.iteration(args.iterations, timer)
            print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))
        if args.json:
            write_json(args.json, result)
    finally:
        run.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
