"""Smoke tests of `lasst bench`: its modes, a tiny model, a few iterations, the JSON it writes."""

import json

import numpy as np

from lasst.bench import clip_image_flops, format_table
from lasst.cli import main
from lasst.scene import write_obj


def _room_files(tmp_path, room) -> tuple:
    """``room`` as an OBJ and a labels ``.npy``."""
    obj = tmp_path / "room.obj"
    write_obj(obj, room.vertices, room.faces, room.colors)
    labels = tmp_path / "labels.npy"
    np.save(labels, room.labels)
    return obj, labels


def _run_bench(tmp_path, room, clip_dir, *options: str) -> dict:
    """``lasst bench`` on ``room`` (floor only, a small CLIP-sized set-up); its JSON."""
    obj, labels = _room_files(tmp_path, room)
    out = tmp_path / "bench.json"
    rc = main(["bench", str(obj), "--labels", str(labels), "--prompt", "floor=wooden floor",
               "--clip", str(clip_dir), "--image-size", "64", "--max-views", "10",
               "--search-image-size", "32", "--score-views", "2", "--fourier-features", "32",
               "--mlp-width", "64", *options, "--json", str(out)])
    assert rc == 0
    return json.loads(out.read_text())


def test_bench_writes_the_measurements(tmp_path, small_room, tiny_clip_dir, tiny_clip, capsys):
    data = _run_bench(tmp_path, small_room, tiny_clip_dir, "--iterations", "2",
                      "--search-candidates", "40")
    stages = {"render", "mlp", "augment", "clip", "loss"}
    for mode in ("reference", "fast"):
        assert data[mode]["iteration_s"] > 0
        assert stages <= set(data[mode]["breakdown"])
        assert sum(data[mode]["breakdown"][k] for k in stages) <= data[mode]["iteration_s"] * 1.01
    assert data["fast"]["peak_rss_mb"] > 0
    assert data["speedup"] == data["reference"]["iteration_s"] / data["fast"]["iteration_s"]
    assert data["clip_floor_s"] > 0 and data["threads"] >= 1 and data["device"] == "cpu"
    # both modes optimise the same function: the first losses agree closely
    ref, fast = data["reference"]["first_iteration_loss"], data["fast"]["first_iteration_loss"]
    assert abs(ref[0] - fast[0]) < 0.02
    printed = capsys.readouterr().out
    assert "speedup reference/fast" in printed and "CLIP floor" in printed
    assert format_table(data) in printed


def test_bench_rejects_unknown_mode(tmp_path, small_room, tiny_clip_dir, capsys):
    obj, labels = _room_files(tmp_path, small_room)
    rc = main(["bench", str(obj), "--labels", str(labels), "--prompt", "floor=wooden floor",
               "--clip", str(tiny_clip_dir), "--iterations", "1", "--modes", "fast,turbo"])
    assert rc == 2
    assert "modes must be among" in capsys.readouterr().err


def test_clip_flops_of_vit_b32_shape(tiny_clip):
    # the tiny model: formula evaluates, scales linearly with the batch
    assert clip_image_flops(tiny_clip, 10) == 10 * clip_image_flops(tiny_clip, 1)


def test_room_benchmark_prints_the_table(tmp_path, tiny_clip_dir, capsys):
    """benchmarks/bench_room.py, the GPU target's prepared command, run small on the CPU."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_room.py"
    spec = importlib.util.spec_from_file_location("bench_room", path)
    bench_room = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_room)
    out = tmp_path / "room.json"
    small = ["image_size=64", "max_views=10", "search_candidates=40", "search_image_size=32",
             "score_views=2", "fourier_features=32", "mlp_width=64"]
    rc = bench_room.main(["--iterations", "3", "--vertices", "8000", "--clip", str(tiny_clip_dir),
                          "--device", "cpu", "--json", str(out)]
                         + [a for s in small for a in ("--set", s)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert [c["name"] for c in data["categories"]] == ["floor", "bed"]
    assert all(c["iterations"] == 3 and c["optimize_s"] > 0 for c in data["categories"])
    assert data["stylize_s"] >= sum(c["optimize_s"] for c in data["categories"])
    assert data["total_s"] >= data["stylize_s"] + data["load_s"] - 1e-6
    assert data["device"] == "cpu" and data["settings"]["image_size"] == 64
    printed = capsys.readouterr().out
    assert bench_room.format_room_table(data) in printed and "60 s target" in printed


def test_reference_run_has_the_same_colour_network_and_leaves_the_generator(small_room,
                                                                            tiny_clip):
    """The reference pattern's displacement head changes neither the colour network nor the
    draws that follow (torch's global generator)."""
    import torch

    from lasst.bench import ReferenceCategoryRun, ReferenceRunEnv
    from lasst.optimize import CategoryRun, run_targets
    from lasst.prompts import resolve_prompts
    from lasst.run_env import RunEnv
    from lasst.settings import StylizeSettings

    s = StylizeSettings(iterations=2, image_size=64, max_views=5, search_image_size=32,
                        score_views=2, fourier_features=32, mlp_width=64)
    specs = resolve_prompts({"floor": "wooden floor"}, small_room.categories())
    colors = torch.from_numpy(small_room.colors)
    nets, draws, losses = [], [], []
    for session_class, run_class in ((RunEnv, CategoryRun),
                                     (ReferenceRunEnv, ReferenceCategoryRun)):
        session = session_class(small_room, s, tiny_clip)
        run = run_class(session, colors, run_targets(session, specs)[0], 0, 1)
        try:
            nets.append(run.net)
            draws.append(torch.rand(4))
            losses.append(run.iteration(0)["total"])
        finally:
            run.close()
    fast, ref = nets
    assert ref.displacement_head is not None and not hasattr(fast, "displacement_head")
    for a, b in zip(fast.trunk.parameters(), ref.trunk.parameters()):
        assert torch.equal(a, b)
    assert torch.equal(draws[0], draws[1])
    assert abs(losses[0] - losses[1]) < 1e-3


def test_bench_culling_mode_times_both_variants_interleaved(tmp_path, small_room, tiny_clip_dir,
                                                            capsys):
    c = _run_bench(tmp_path, small_room, tiny_clip_dir, "--iterations", "3",
                   "--modes", "culling")["culling"]
    assert c["interleaved"] and c["iterations_timed"] == 2
    for variant in ("culled", "two_sided"):
        assert c[variant]["iteration"] > 0 and c[variant]["render"] > 0
        assert c[variant]["raycast"] > 0
    assert c["slowdown"] == c["culled"]["iteration"] / c["two_sided"]["iteration"] - 1
    assert "culling:" in capsys.readouterr().out


def test_bench_eager_mode_and_the_floors_of_each_stage(tmp_path, small_room, tiny_clip_dir,
                                                       capsys):
    data = _run_bench(tmp_path, small_room, tiny_clip_dir, "--iterations", "2",
                      "--search-candidates", "40", "--modes", "fast,eager")
    assert set(data) >= {"fast", "eager"} and "reference" not in data
    assert data["eager"]["kernels"] == "eager" and data["eager"]["kernels_reason"] == "compile=off"
    # compile=auto leaves the tiny test CLIP eager, and says why
    assert data["fast"]["kernels"] == "eager" and "small" in data["fast"]["kernels_reason"]
    assert data["vcdn_floor_s"] > 0 and data["vcdn_gflop_per_iteration"] > 0
    assert data["fast_over_clip_floor"] == data["fast"]["iteration_s"] / data["clip_floor_s"]
    printed = capsys.readouterr().out
    assert "VCDN floor" in printed and "fast against the floors" in printed
    assert "eager against the floors" in printed
    # the load-robust figures: each mode's process CPU time against the floor in CPU seconds
    assert data["clip_floor_cpu_s"] > 0 and data["matmul_cpu_gflops_per_thread"] > 0
    for mode in ("fast", "eager"):
        assert data[mode]["iteration_cpu_s"] > 0
        assert data[f"{mode}_cpu_over_clip_floor_cpu"] == (data[mode]["iteration_cpu_s"]
                                                           / data["clip_floor_cpu_s"])
    assert "CLIP floor in CPU time" in printed and printed.count("compile (once") <= 1
