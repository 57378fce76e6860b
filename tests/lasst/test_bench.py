"""Smoke test of `lasst bench`: both modes, a tiny model, two iterations, the JSON of issue 5."""

import json

import numpy as np

from lasst.bench import clip_image_flops, format_table
from lasst.cli import main
from lasst.scene import write_obj


def test_bench_writes_the_measurements(tmp_path, small_room, tiny_clip_dir, tiny_clip, capsys):
    obj = tmp_path / "room.obj"
    write_obj(obj, small_room.vertices, small_room.faces, small_room.colors)
    labels = tmp_path / "labels.npy"
    np.save(labels, small_room.labels)
    out = tmp_path / "bench.json"
    rc = main(["bench", str(obj), "--labels", str(labels), "--prompt", "floor=wooden floor",
               "--clip", str(tiny_clip_dir), "--iterations", "2", "--image-size", "64",
               "--max-views", "10", "--search-candidates", "40", "--search-image-size", "32",
               "--score-views", "2", "--fourier-features", "32", "--mlp-width", "64",
               "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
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
    obj = tmp_path / "room.obj"
    write_obj(obj, small_room.vertices, small_room.faces, small_room.colors)
    labels = tmp_path / "labels.npy"
    np.save(labels, small_room.labels)
    rc = main(["bench", str(obj), "--labels", str(labels), "--prompt", "floor=wooden floor",
               "--clip", str(tiny_clip_dir), "--iterations", "1", "--modes", "fast,turbo"])
    assert rc == 2
    assert "modes must be among" in capsys.readouterr().err


def test_clip_flops_of_vit_b32_shape(tiny_clip):
    # the tiny model: formula evaluates, scales linearly with the batch
    assert clip_image_flops(tiny_clip, 10) == 10 * clip_image_flops(tiny_clip, 1)
