"""`lasst bench`: time the released code's compute pattern against lasst's fast path.

The modes run in one process on the same scene, model, prompts and seed, through the same
stage methods as `stylize` (`lasst.optimize.CategoryRun`):

- `reference`: float32 CLIP with trainable weights (weight gradients computed), the model's
  default attention kernel, the MLP with its displacement head on every vertex and masked
  afterwards, views ray-cast in the loop, kornia's augmentation modules, the two augmentation
  batches in two CLIP calls, categories one after another;
- `fast`: the project's default path for the given settings (compiled kernels where
  `compile` allows; the compile, once per process, is timed apart, before the iterations);
- `eager`: the fast path with `compile=off`, the same run's before/after of the compiled
  kernels;
- `culling`: the fast path with back faces culled against the same path drawing both sides,
  the two runs alive at once and their iterations interleaved (A, B, A, B, ...), so that load
  from other processes falls on both alike.

Medians leave out each mode's first iteration (kernel warm-up). `fast` runs first, so its peak
resident memory is measured before the reference model exists.
Each heavy stage has its own floor: CLIP's is the image tower's FLOPs for forward plus
backward-to-input of one iteration's batch, the VCDN's its forward plus backward on the
largest category, each over a matrix-product rate measured in the same run in the stage's
precision.
"""

from __future__ import annotations

import contextlib
import gc
import platform
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from ..atomic import write_json
from ..clip import ClipGuide, clip_image_flops, load_clip
from ..optimize import CategoryRun, run_targets
from ..prompts import PromptSpec
from ..render import rasterize_hits
from ..scene import Scene
from ..run_env import RunEnv, configure_threads
from ..settings import StylizeSettings
from ..vcdn import VCDN, mlp_uses_bf16, stylized_colors

MODES = ("reference", "fast", "eager", "culling")


class StageTimer:
    """Accumulates wall time per named stage of one iteration. On CUDA it synchronises at
    each stage boundary so the time lands in the stage that spent it."""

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


class ReferenceRunEnv(RunEnv):
    """The released pattern's run environment: kornia's augmentation modules themselves."""

    def __init__(self, scene: Scene, settings: StylizeSettings, clip: ClipGuide) -> None:
        super().__init__(scene, settings.replace(compile="off"), clip)
        self.augments = self.build_augments(fused=False)


class ReferenceCategoryRun(CategoryRun):
    """The released code's compute pattern, for timing only: the MLP (with its unused
    displacement head) on every vertex and masked afterwards, Fourier features recomputed
    every step, views ray-cast in the loop, the augmentation batches in separate CLIP calls.
    The function optimised is the same as `CategoryRun`'s."""

    def build_network(self, generator: torch.Generator) -> VCDN:
        net = super().build_network(generator)
        width = self.settings.mlp_width
        # built without touching torch's global generator and initialised after the colour
        # network, so that network is the same as the fast path's
        with torch.random.fork_rng(devices=[]):
            head = nn.Sequential(nn.Linear(width, width), nn.ReLU(), nn.Linear(width, width),
                                 nn.ReLU(), nn.Linear(width, 3))
        VCDN._init_from(generator, list(head))
        net.displacement_head = head       # excluded from the optimiser by its name
        return net

    def prepare_inputs(self) -> None:
        self.mlp_bf16 = False
        unit = self.run_env.unit
        self.points = torch.from_numpy(unit.astype(np.float32)).to(self.device)
        mask = np.zeros(len(unit), dtype=bool)
        mask[self.free] = True
        self.mask = torch.from_numpy(mask).to(self.device).unsqueeze(1)

    def start_rendering(self) -> None:
        """Views are ray-cast in the loop."""

    def mlp(self) -> torch.Tensor:
        hidden = self.net.hidden(self.net.encode(self.points))
        residual = torch.tanh(self.net.color_head(hidden)) / 2
        self.net.displacement_head(hidden)             # computed and discarded, as released
        styled = stylized_colors(self.colors, residual)
        return torch.where(self.mask, styled, self.colors)

    def augment(self, images: torch.Tensor) -> list[torch.Tensor]:
        return [augment(images) for augment in self.run_env.augments]


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB (Linux reports KiB)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024.0 if sys.platform != "darwin" else peak / (1024.0 * 1024.0)


def vcdn_flops(settings: StylizeSettings, vertices: int) -> float:
    """FLOPs of the VCDN's forward plus backward (input gradients of every layer but the first,
    and all weight gradients: about three times the forward) on `vertices` vertices."""
    w, f = settings.mlp_width, settings.fourier_features
    first = (3 + 2 * f) * w
    rest = settings.mlp_depth * w * w + 2 * w * w + 3 * w   # trunk, colour head
    forward = 2 * vertices * (first + rest)
    return forward + forward + 2 * vertices * rest


def matmul_gflops(device: torch.device, dtype: torch.dtype, m: int = 512, k: int = 768,
                  n: int = 3072, seconds: float = 0.5) -> float:
    """Measured rate of a CLIP-shaped matrix product (m x k @ k x n), GFLOP/s."""
    a = torch.randn(m, k, device=device, dtype=dtype)
    b = torch.randn(k, n, device=device, dtype=dtype)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for _ in range(3):
        a @ b
    sync()
    reps, start = 0, time.perf_counter()
    while True:
        for _ in range(10):
            a @ b
        reps += 10
        sync()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            break
    return 2.0 * m * k * n * reps / elapsed / 1e9


def matmul_cpu_gflops(dtype: torch.dtype, m: int = 512, k: int = 768, n: int = 3072,
                      windows: int = 5) -> float:
    """The same product's rate per CPU second on one thread (the CPU time of the calling
    thread, which other processes' load barely changes), the best of `windows` windows."""
    a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for _ in range(3):
            a @ b
        best = 0.0
        for _ in range(windows):
            start = time.thread_time()
            for _ in range(10):
                a @ b
            best = max(best, 2.0 * m * k * n * 10 / max(time.thread_time() - start, 1e-9))
    finally:
        torch.set_num_threads(threads)
    return best / 1e9


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def time_mode(mode: str, scene: Scene, specs: list[PromptSpec], settings: StylizeSettings,
              guide: ClipGuide, log: Callable[[str], None]) -> dict:
    """Run `settings.iterations` iterations per category in `mode`; per-iteration medians."""
    reference = mode == "reference"
    if mode == "eager":
        settings = settings.replace(compile="off")
    run_env = (ReferenceRunEnv(scene, settings, guide) if reference
               else RunEnv(scene, settings, guide, log))
    run_class = ReferenceCategoryRun if reference else CategoryRun
    timer = StageTimer(run_env.device)
    colors = torch.from_numpy(scene.colors).to(run_env.device)
    totals: list[float] = []
    # CPU seconds of the whole process (every thread, the background ray cast included): on a
    # shared machine less disturbed by other processes than wall time
    cpu_totals: list[float] = []
    stages: dict[str, list[float]] = {k: [] for k in StageTimer.STAGES}
    first_losses, setup = [], 0.0
    for index, target in enumerate(run_targets(run_env, specs)):
        run = run_class(run_env, colors, target, index, len(specs), log)
        setup += run.preprocess_seconds
        try:
            for it in range(settings.iterations):
                timer.reset()
                t, c = time.perf_counter(), time.process_time()
                losses = run.iteration(it, timer)
                totals.append(time.perf_counter() - t)
                cpu_totals.append(time.process_time() - c)
                for k, v in timer.seconds.items():
                    stages[k].append(v)
                if it == 0:
                    first_losses.append(losses["total"])
            final, _ = run.finish()
            if settings.category_mode == "in_turn":
                colors = final
        finally:
            run.close()
        log(f"{mode}: {target.name} done, median {_median(totals[-settings.iterations:]):.3f}"
            f" s/iteration")
    # The mode's very first iteration builds kernels (oneDNN, autocast caches): leave it out.
    skip = 1 if len(totals) > 1 else 0
    totals, cpu_totals = totals[skip:], cpu_totals[skip:]
    stages = {k: v[skip:] for k, v in stages.items()}
    breakdown = {k: _median(v) for k, v in stages.items()}
    breakdown["outside_clip"] = _median([t - c for t, c in zip(totals, stages["clip"])])
    return {"iteration_s": _median(totals), "iteration_cpu_s": _median(cpu_totals),
            "breakdown": breakdown,
            "iterations_timed": len(totals), "setup_s": round(setup, 3),
            "kernels": run_env.kernels.mode, "kernels_reason": run_env.kernels.reason,
            "compile_s": round(run_env.kernels.compile_seconds, 2),
            "clip_precision": guide.precision, "attention": guide.attention,
            "first_iteration_loss": first_losses, "peak_rss_mb": round(peak_rss_mb(), 1)}


def time_culling(scene: Scene, specs: list[PromptSpec], settings: StylizeSettings,
                 guide: ClipGuide, log: Callable[[str], None]) -> dict:
    """The fast path with back faces culled and drawing both sides, the first target's run of
    each alive at once, iterations interleaved (culled, two-sided, culled, ...); per-iteration
    medians, each variant's first iteration left out."""
    variants = {"culled": True, "two_sided": False}
    runs, timers, totals = {}, {}, {}
    for name, cull in variants.items():
        st = settings.replace(cull_back_faces=cull)
        run_env = RunEnv(scene, st, guide)
        target = run_targets(run_env, specs)[0]
        colors = torch.from_numpy(scene.colors).to(run_env.device)
        runs[name] = CategoryRun(run_env, colors, target, 0, 1, log)
        timers[name] = StageTimer(run_env.device)
        totals[name] = {"iteration": [], **{k: [] for k in StageTimer.STAGES}}
    try:
        for it in range(settings.iterations):
            for name, run in runs.items():
                timer = timers[name]
                timer.reset()
                t = time.perf_counter()
                run.iteration(it, timer)
                totals[name]["iteration"].append(time.perf_counter() - t)
                for k, v in timer.seconds.items():
                    totals[name][k].append(v)
    finally:
        for run in runs.values():
            run.close()
    out: dict = {"interleaved": True, "iterations_timed": max(settings.iterations - 1, 1)}
    for name, series in totals.items():
        skip = 1 if len(series["iteration"]) > 1 else 0
        out[name] = {k: _median(v[skip:]) for k, v in series.items()}
    # the ray cast alone (in a run it overlaps the iteration in a background thread): one
    # iteration's views, both contexts, interleaved
    cams = runs["culled"].draw_cameras()
    casts: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(max(5, settings.iterations)):
        for name, run in runs.items():
            t = time.perf_counter()
            rasterize_hits(run.run_env.ctx, cams)
            casts[name].append(time.perf_counter() - t)
    for name in runs:
        out[name]["raycast"] = _median(casts[name])
    out["slowdown"] = out["culled"]["iteration"] / out["two_sided"]["iteration"] - 1.0
    log(f"culling: culled {out['culled']['iteration']:.3f} s, two-sided "
        f"{out['two_sided']['iteration']:.3f} s per iteration ({100 * out['slowdown']:+.1f}%)")
    return out


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def format_table(result: dict) -> str:
    modes = [m for m in ("reference", "eager", "fast") if m in result]
    if not modes:
        return format_culling(result)
    ratio = len(modes) >= 2 and "reference" in modes
    rows = [("stage", *modes, "reference/fast" if ratio and "fast" in modes else "")]
    keys = ["iteration_s", *StageTimer.STAGES, "outside_clip"]
    for key in keys:
        vals = [result[m]["iteration_s"] if key == "iteration_s" else result[m]["breakdown"][key]
                for m in modes]
        r = (f"{vals[0] / vals[-1]:.1f}x" if ratio and "fast" in modes and vals[-1] > 0
             else "")
        rows.append(("iteration" if key == "iteration_s" else key,
                     *(f"{v:.3f} s" for v in vals), r))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    for m in modes:
        kernels = result[m].get("kernels", "eager")
        lines.append(f"{m}: peak RSS {result[m]['peak_rss_mb']:.0f} MiB, CLIP "
                     f"{result[m]['clip_precision']}, attention {result[m]['attention']}, "
                     f"kernels {kernels}" + (f" ({result[m]['kernels_reason']})"
                                             if kernels == "eager" and m != "reference"
                                             and result[m].get("kernels_reason") else ""))
    if "fast" in result:
        f = result["fast"]
        share = f["breakdown"]["outside_clip"] / f["iteration_s"] if f["iteration_s"] else 0
        lines.append(f"fast: outside CLIP {100 * share:.0f}% of the iteration")
        if f.get("kernels") == "compiled":
            lines.append(f"compile (once per process, cached on disk; not in the iterations): "
                         f"{f['compile_s']:.1f} s")
    for m in modes:
        if "iteration_cpu_s" in result[m]:
            lines.append(f"{m}: {result[m]['iteration_cpu_s']:.3f} CPU s per iteration (all "
                         f"threads, against {result[m]['iteration_s']:.3f} s wall)")
    lines.append(f"CLIP floor {result['clip_floor_s']:.3f} s/iteration "
                 f"({result['clip_gflop_per_iteration']:.0f} GFLOP at "
                 f"{result['matmul_gflops'][result['floor_precision']]:.0f} GFLOP/s "
                 f"{result['floor_precision']}; float32 "
                 f"{result['matmul_gflops']['float32']:.0f} GFLOP/s)")
    if "clip_floor_cpu_s" in result:
        lines.append(f"CLIP floor in CPU time {result['clip_floor_cpu_s']:.3f} CPU s/iteration "
                     f"(at one thread's {result['matmul_cpu_gflops_per_thread']:.0f} GFLOP per "
                     f"CPU s)" + "".join(f"; {m} {result[f'{m}_cpu_over_clip_floor_cpu']:.2f}x"
                                         for m in ("eager", "fast")
                                         if f"{m}_cpu_over_clip_floor_cpu" in result))
    if "vcdn_floor_s" in result:
        lines.append(f"VCDN floor {result['vcdn_floor_s']:.3f} s/iteration "
                     f"({result['vcdn_gflop_per_iteration']:.0f} GFLOP on the largest category "
                     f"at the {result['vcdn_floor_precision']} rate)")
    for m in ("eager", "fast"):
        if m in result:
            b, floor = result[m]["breakdown"], result["clip_floor_s"]
            lines.append(f"{m} against the floors: iteration "
                         f"{result[m]['iteration_s'] / floor:.2f}x the CLIP floor; CLIP stage "
                         f"{b['clip'] / floor:.2f}x its floor"
                         + (f", VCDN stage {b['mlp'] / result['vcdn_floor_s']:.2f}x its floor"
                            if "vcdn_floor_s" in result else ""))
    if result.get("speedup"):
        lines.append(f"speedup reference/fast: {result['speedup']:.1f}x")
    lines.append(f"device {result['device']}, {result['threads']} threads")
    if "culling" in result:
        lines.append(format_culling(result))
    return "\n".join(lines)


def format_culling(result: dict) -> str:
    c = result["culling"]
    rows = [("stage", "culled", "two-sided")]
    for key in ("iteration", *StageTimer.STAGES, "raycast"):
        rows.append((key, f"{c['culled'][key]:.3f} s", f"{c['two_sided'][key]:.3f} s"))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = ["  ".join(x.ljust(w) for x, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    lines.append(f"culling: {100 * c['slowdown']:+.1f}% per iteration (interleaved, "
                 f"{c['iterations_timed']} iterations each; device {result['device']}, "
                 f"{result['threads']} threads)")
    return "\n".join(lines)


def _floor(guide: ClipGuide, settings: StylizeSettings) -> dict:
    images = settings.n_views * settings.n_augs
    flops = clip_image_flops(guide, images)
    # the best of several short windows: the floor is what the hardware can do, and load from
    # other processes only ever slows a window down
    rates = {"float32": max(matmul_gflops(guide.device, torch.float32, seconds=0.2)
                            for _ in range(5))}
    if guide.precision in ("bfloat16", "float16"):   # float16: CUDA's default precision
        rates[guide.precision] = max(matmul_gflops(guide.device, getattr(torch, guide.precision),
                                                   seconds=0.2) for _ in range(5))
    out = {"clip_gflop_per_iteration": flops / 1e9, "matmul_gflops": rates,
           "floor_precision": guide.precision,
           "clip_floor_s": flops / (rates[guide.precision] * 1e9)}
    if guide.device.type == "cpu":
        # the floor in CPU seconds: what the tower's products cost at one thread's rate
        cpu_rate = matmul_cpu_gflops(getattr(torch, guide.precision))
        out.update(matmul_cpu_gflops_per_thread=cpu_rate,
                   clip_floor_cpu_s=flops / (cpu_rate * 1e9))
    return out


def run_bench(scene: Scene, specs: list[PromptSpec], settings: StylizeSettings, model_id: str,
              json_path: str | None, modes: list[str],
              log: Callable[[str], None] | None = None) -> int:
    """Time `modes` (of "reference", "fast", "culling"), print the table, write JSON; returns 0."""
    log = log or (lambda msg: print(msg, file=sys.stderr))
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise ValueError(f"modes must be among {', '.join(MODES)}; got {', '.join(modes) or 'none'}")
    threads = configure_threads(settings)
    result: dict = {"model_id": model_id, "iterations": settings.iterations,
                    "vertices": int(len(scene.vertices)), "faces": int(len(scene.faces)),
                    "categories": {s.category.name: int((scene.labels == s.category.id).sum())
                                   for s in specs},
                    "threads": threads, "machine": cpu_name(), "torch": torch.__version__}
    for mode in sorted(set(modes), key=lambda m: MODES.index(m) if m != "reference" else 9):
        if mode == "culling":
            guide = load_clip(model_id, settings.device, settings.precision)
            result["culling"] = time_culling(scene, specs, settings, guide, log)
            result["device"] = str(guide.device)
            del guide
            gc.collect()
            continue
        if mode in ("fast", "eager"):
            guide = load_clip(model_id, settings.device, settings.precision)
        else:
            guide = load_clip(model_id, settings.device, "float32", attention="default")
            guide.model.requires_grad_(True)   # the released code left CLIP trainable
            guide.cls_only_last_layer = False   # and ran the whole last layer
        log(f"{mode}: CLIP {model_id} on {guide.device} ({guide.precision})")
        result[mode] = time_mode(mode, scene, specs, settings, guide, log)
        result["device"] = str(guide.device)
        if mode == "fast" or "clip_floor_s" not in result:
            result.update(_floor(guide, settings))
        del guide
        gc.collect()
    free = max(result["categories"].values())
    if "clip_floor_s" in result:
        vcdn = vcdn_flops(settings, free)
        precision = ("bfloat16" if mlp_uses_bf16(settings, torch.device(result["device"]))
                     else "float32")
        rate = result["matmul_gflops"].get(precision) or max(
            matmul_gflops(torch.device(result["device"]), torch.bfloat16, seconds=0.2)
            for _ in range(5))
        result["matmul_gflops"].setdefault(precision, rate)
        result.update(vcdn_gflop_per_iteration=vcdn / 1e9, vcdn_floor_precision=precision,
                      vcdn_floor_s=vcdn / (rate * 1e9))
    if "fast" in result and "clip_floor_s" in result:
        result["fast_over_clip_floor"] = result["fast"]["iteration_s"] / result["clip_floor_s"]
    for m in ("fast", "eager"):
        if m in result and "clip_floor_cpu_s" in result:
            result[f"{m}_cpu_over_clip_floor_cpu"] = (result[m]["iteration_cpu_s"]
                                                       / result["clip_floor_cpu_s"])
    result["speedup"] = (result["reference"]["iteration_s"] / result["fast"]["iteration_s"]
                         if "reference" in result and "fast" in result else None)
    result["settings"] = settings.to_dict()
    print(format_table(result))
    if json_path:
        write_json(json_path, result)
        log(f"wrote {json_path}")
    return 0
