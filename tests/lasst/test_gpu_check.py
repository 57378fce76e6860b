"""`benchmarks/gpu_check.sh --device cpu --quick`: the GPU readiness check's every step, on the
CPU with a tiny model and a few iterations, so the script is known to run the day a GPU is
lent."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCAN = REPO / ".." / "shared" / "scans" / "scene0470_00"

pytestmark = pytest.mark.skipif(not (SCAN / "scene0470_00_vh_clean_2.ply").is_file(),
                                reason=f"the real ScanNet scan is not at {SCAN}")


def test_gpu_check_quick_on_cpu(tiny_clip_dir, tmp_path):
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if not k.startswith("LASST_")}
    env.update(LASST_CLIP_MODEL=str(tiny_clip_dir), PYTHON=sys.executable, OUT=str(out))
    proc = subprocess.run([str(REPO / "benchmarks" / "gpu_check.sh"), "--device", "cpu",
                           "--quick"], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    record = json.loads((out / "gpu_check.json").read_text())
    assert record["failed"] == [] and record["machine"]["device"] == "cpu"
    steps = record["steps"]
    assert set(steps) == {"stylise", "bench", "job", "agreement"}
    # two categories under the default precision and float16
    runs = steps["stylise"]["runs"]
    assert runs["float16"]["precision"] == "float16"
    for run in runs.values():
        assert [c["name"] for c in run["categories"]] == ["floor", "chair"]
        assert all(c["iteration_s"] > 0 for c in run["categories"])
    for name in ("before.png", "after_auto.png", "after_float16.png"):
        assert (out / name).stat().st_size > 1000
    # fast against reference, the CLIP floor and the stage breakdown
    bench = steps["bench"]["default"]
    assert bench["fast"]["clip_precision"] in ("float32", "bfloat16")
    assert bench["speedup"] > 0 and bench["clip_floor_s"] > 0
    assert {"render", "clip", "mlp"} <= set(bench["fast"]["breakdown"])
    assert 0 < steps["bench"]["render_threads_4"]["render_share"] < 1
    # the job through lasst serve and its worker: the bag named as skipped in the job's status
    job = steps["job"]
    assert job["status"] == "succeeded" and job["device"] == "cpu"
    [bag] = job["skipped"]
    assert bag["name"] == "bag" and bag["views_found"] < bag["min_views"] == 90
    assert [c["name"] for c in job["timings"]["categories"]] == ["floor"]
    # agreement of the device's colours with CPU float32, as figures
    agree = steps["agreement"]
    assert agree["cpu_precision"] == "float32"
    assert agree["mean_abs_change_cpu"] > 0
    assert 0.9 < agree["change_cosine"] <= 1.0 and agree["max_abs_difference"] < 0.05
