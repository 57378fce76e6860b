"""Per-iteration benchmark of lasst's fast path against the released code's compute pattern.

Builds (once, cached) a ScanNet-sized synthetic room and a randomly initialised CLIP with
ViT-B/32's shape, then runs the same code as `lasst bench` (lasst.bench.run_bench):

    python benchmarks/bench_iteration.py --iterations 8 --json benchmarks/results/cpu.json

`--modes culling --room open` times back-face culling against two-sided rendering on a
single-sided open room (walls one triangle thick, as real scans), the two interleaved.

Any `lasst bench` setting can follow as `--set NAME=VALUE` (e.g. `--set mlp_precision=bfloat16`).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from lasst.bench import run_bench
from lasst.prompts import resolve_prompts
from lasst.settings import StylizeSettings
from lasst.testing.synthetic import make_open_room, make_room
from lasst.testing import save_tiny_clip, save_vit_b32_sized_clip

CACHE = Path.home() / ".cache" / "lasst" / "bench"


def _model(kind: str) -> str:
    target = CACHE / f"clip-{kind}"
    if not (target / "config.json").is_file():
        (save_vit_b32_sized_clip if kind == "vit-b32" else save_tiny_clip)(target)
    return str(target)


def add_run_options(parser: argparse.ArgumentParser, default_prompts: str) -> None:
    """The options every benchmark of a synthetic room shares (prompts, model, device, output,
    settings)."""
    parser.add_argument("--prompt", action="append", default=None, metavar="CATEGORY=TEXT",
                        help=f"repeatable (default: {default_prompts})")
    parser.add_argument("--clip", default="vit-b32",
                        help="vit-b32 (random weights, ViT-B/32 shape), tiny, or a model dir/id")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--json", default=None, metavar="OUT.json")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="any StylizeSettings field")


def settings_from_options(args: argparse.Namespace) -> StylizeSettings:
    overrides = dict(item.split("=", 1) for item in args.set)
    overrides.update(iterations=args.iterations, device=args.device)
    return StylizeSettings.from_dict(overrides)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=8, help="timed iterations per category")
    parser.add_argument("--vertices", type=int, default=90000, help="synthetic room size")
    parser.add_argument("--room", choices=("boxes", "open"), default="boxes",
                        help="boxes: closed thick boxes (make_room); open: single-sided sheets "
                             "facing in, like a real scan (make_open_room)")
    parser.add_argument("--modes", default="reference,fast",
                        help="comma separated: reference, fast, eager (fast uncompiled), culling")
    add_run_options(parser, "floor=wooden floor")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    settings = settings_from_options(args)
    scene = (make_open_room(target_vertices=args.vertices) if args.room == "open"
             else make_room(target_vertices=args.vertices))
    prompts = dict(p.split("=", 1) for p in (args.prompt or ["floor=wooden floor"]))
    specs = resolve_prompts(prompts, scene.categories())
    model = _model(args.clip) if args.clip in ("vit-b32", "tiny") else args.clip
    return run_bench(scene, specs, settings, model, args.json,
                     [m.strip() for m in args.modes.split(",") if m.strip()])


if __name__ == "__main__":
    sys.exit(main())
