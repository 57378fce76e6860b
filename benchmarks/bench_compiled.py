"""The compiled kernels against the eager ones, stage by stage, interleaved in one process.

CLIP's image tower (forward and backward to the input, one iteration's 10 images) and the VCDN
(forward and backward on a category's vertices) run compiled and eager in turn (compiled,
eager, compiled, ...), so that load from other processes on a shared machine falls on both
alike; each against its floor (its FLOPs at the best matrix-product rate measured in the same
run). The compile time (disk cache cold or warm) is reported apart.

    python benchmarks/bench_compiled.py --clip vit-b32 --vertices 15000 --repeats 9 \
        --json benchmarks/results/compiled-stages-cpu-epyc.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from lasst import compiling
from lasst.atomic import write_json
from lasst.bench import cpu_name, matmul_gflops, vcdn_flops
from lasst.clip import clip_image_flops, load_clip
from lasst.settings import StylizeSettings
from lasst.testing import save_vit_b32_sized_clip
from lasst.vcdn import VCDN, mlp_uses_bf16


def _clip_step(guide, x):
    x = x.detach().requires_grad_(True)
    guide.encode_images(x, normalized=True).sum().backward()


def _vcdn_step(kernels, net, encoded, bf16):
    net.zero_grad()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        residual = kernels.vcdn(net, encoded)
    residual.float().sum().backward()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clip", default="vit-b32", help="vit-b32 (random, ViT-B/32-shaped) "
                        "or a model directory")
    parser.add_argument("--vertices", type=int, default=15000)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.clip == "vit-b32":
        directory = Path.home() / ".cache" / "lasst" / "bench" / "vitb32"
        if not (directory / "config.json").is_file():
            save_vit_b32_sized_clip(directory)
        args.clip = str(directory)
    from lasst.session import configure_threads

    settings = StylizeSettings(compile="on", threads=args.threads)
    threads = configure_threads(settings)
    guide = load_clip(args.clip, "cpu", settings.precision)
    bf16 = mlp_uses_bf16(settings, guide.device)
    kernels = compiling.prepare_kernels(guide, settings, bf16, print)
    tower = guide.compiled_tower
    x = torch.rand(settings.n_views * settings.n_augs, 3, guide.image_size, guide.image_size)
    net = VCDN(settings.fourier_features, settings.fourier_sigma, settings.mlp_width,
               settings.mlp_depth, True)
    net.set_step(150, 700)
    encoded = net.encode(torch.rand(args.vertices, 3) * 2 - 1)
    encoded = encoded.bfloat16() if bf16 else encoded
    times: dict[str, list[float]] = {k: [] for k in ("clip_compiled", "clip_eager",
                                                     "vcdn_compiled", "vcdn_eager")}
    for r in range(args.repeats + 1):
        for name, run in (
                ("clip_compiled", lambda: (setattr(guide, "compiled_tower", tower),
                                           _clip_step(guide, x))),
                ("clip_eager", lambda: (setattr(guide, "compiled_tower", None),
                                        _clip_step(guide, x))),
                ("vcdn_compiled", lambda: _vcdn_step(kernels, net, encoded, bf16)),
                ("vcdn_eager", lambda: _vcdn_step(compiling.EAGER, net, encoded, bf16))):
            t = time.perf_counter()
            run()
            if r:      # the first round warms each path up
                times[name].append(time.perf_counter() - t)
    rate = max(matmul_gflops(guide.device, torch.bfloat16 if bf16 else torch.float32,
                             seconds=0.2) for _ in range(5))
    clip_floor = clip_image_flops(guide, x.shape[0]) / (rate * 1e9)
    vcdn_floor = vcdn_flops(settings, args.vertices) / (rate * 1e9)
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {"machine": cpu_name(), "threads": threads, "torch": torch.__version__,
              "kernels": kernels.mode, "compile_s": round(kernels.compile_seconds, 1),
              "matmul_gflops": rate, "clip_floor_s": clip_floor, "vcdn_floor_s": vcdn_floor,
              "vertices": args.vertices, "median_s": med, "all_s": times}
    for stage, floor in (("clip", clip_floor), ("vcdn", vcdn_floor)):
        c, e = med[f"{stage}_compiled"], med[f"{stage}_eager"]
        print(f"{stage}: compiled {c:.3f} s ({c / floor:.2f}x floor), eager {e:.3f} s "
              f"({e / floor:.2f}x floor), floor {floor:.3f} s; eager/compiled {e / c:.2f}x")
    print(f"compile: {kernels.mode}, {kernels.compile_seconds:.1f} s; {rate:.0f} GFLOP/s; "
          f"{cpu_name()}, {threads} threads")
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
