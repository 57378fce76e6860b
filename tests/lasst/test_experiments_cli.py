"""`lasst experiment run` as a user runs it: a real subprocess on three synthetic rooms (two in
the ScanNet layout, one in SceneNN's, one with predicted labels), the default matrix, two seeds
and a saved tiny CLIP; the table is checked against the runs' own reports, and a second run
resumes."""

import csv
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lasst.testing.synthetic import make_room, write_scannet_pair, write_scenenn

# tiny and fast: the point is the bookkeeping, not the styling. ratio_max: with mask=none the
# whole room is the target, and in these small rooms it fills most of every candidate view
OPTIONS = """
[options]
ratio_max = 0.95
image_size = 32
n_views = 2
n_augs = 1
max_views = 6
min_views = 2
score_views = 2
search_candidates = 30
search_image_size = 24
fourier_features = 8
mlp_width = 16
mlp_depth = 1
render_ahead = false
"""


def run_lasst(*args, cwd=None, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    return subprocess.run([sys.executable, "-m", "lasst", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, env=env)


@pytest.fixture(scope="module")
def experiment_file(tmp_path_factory, tiny_clip_dir):
    d = tmp_path_factory.mktemp("experiment")
    a, b, c = (make_room(seed=s, target_vertices=800) for s in (11, 12, 13))
    write_scannet_pair(a, d / "a", "scene0011_00")
    write_scannet_pair(b, d / "b", "scene0012_00")
    write_scenenn(c, d / "c", "013")
    predicted = a.labels.copy()
    predicted[predicted == 6] = 1            # a segmentation that misses the sofa
    np.savetxt(d / "a" / "predicted.txt", predicted, fmt="%d")
    (d / "experiment.toml").write_text(f'''
name = "three rooms"
seeds = [0, 1]
iterations = 1
clip = "{tiny_clip_dir}"
{OPTIONS}
[scenes.a]
dataset = "scannet"
mesh = "a/scene0011_00_vh_clean_2.ply"
predicted_labels = "a/predicted.txt"

[scenes.b]
dataset = "scannet"
mesh = "b/scene0012_00_vh_clean_2.ply"

[scenes.c]
dataset = "scenenn"
mesh = "c/013.ply"
labels = "c/013.xml"

[[runs]]
scene = "a"
prompts = {{ floor = "wooden floor", table = "steel table" }}

[[runs]]
scene = "b"
prompts = {{ floor = "marble floor" }}

[[runs]]
scene = "c"
prompts = {{ wall = "brick wall" }}
''')
    return d / "experiment.toml"


def _eval(cat):
    return cat["clip_score_eval"] if "clip_score_eval" in cat else cat["clip_score"]


def test_experiment_run_table_matches_reports_and_resumes(experiment_file, tmp_path):
    out = tmp_path / "out"
    proc = run_lasst("experiment", "run", experiment_file, "--out", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "32 jobs run, 0 already finished, 0 failed" in proc.stderr
    for name in ("table2.csv", "table2.json", "runs.csv", "table2.png", "experiment.json"):
        assert (out / name).stat().st_size > 0, name
    table = json.loads((out / "table2.json").read_text())
    assert [(s["run"], s["variant"], s["reason"]) for s in table["skipped"]] == [
        (1, "mask=predicted", "scene 'b' has no predicted labels"),
        (2, "mask=predicted", "scene 'c' has no predicted labels")]
    assert table["failures"] == []
    job_dirs = sorted(p.name for p in (out / "runs").iterdir())
    assert len(job_dirs) == 32

    rows = {(r["variant"], r["dataset"]): r for r in table["rows"]}
    assert rows[("base", "all")]["n_runs"] == 6
    assert rows[("base", "scannet")]["n_runs"] == 4
    assert rows[("base", "scenenn")]["n_runs"] == 2
    assert ("mask=predicted", "scenenn") not in rows
    assert rows[("mask=predicted", "all")]["n_runs"] == 2
    # every cell from the jobs' own report.json files
    reports = {j: json.loads((out / "runs" / j / "report.json").read_text()) for j in job_dirs}
    for (variant, dataset), row in rows.items():
        reps = [reports[j] for j in row["job_ids"]]
        assert all(r["settings"]["seed"] in (0, 1) for r in reps)
        per_job = [statistics.fmean(_eval(c) for c in r["categories"]) for r in reps]
        cats = [c for r in reps for c in r["categories"]]
        assert row["n_runs"] == len(reps) and row["n_categories"] == len(cats)
        assert row["clip_score_eval_mean"] == pytest.approx(statistics.fmean(per_job), abs=1e-12)
        assert row["clip_score_eval_sd"] == pytest.approx(statistics.stdev(per_job), abs=1e-12)
        opt = [c["optimize_seconds"] for c in cats]
        assert row["optimize_seconds_mean"] == pytest.approx(statistics.fmean(opt), abs=1e-12)
        assert row["optimize_seconds_sd"] == pytest.approx(statistics.stdev(opt), abs=1e-12)
        assert row["preprocess_seconds_mean"] == pytest.approx(
            statistics.fmean(c["preprocess_seconds"] for c in cats), abs=1e-12)
        assert row["device"] == ", ".join(sorted({r["device"] for r in reps}))
        settings = reps[0]["settings"]
        assert (row["sampling"], row["mask"], row["regularization"]) == (
            settings["sampling"], settings["mask"], settings["regularization"])
        assert all(r["settings"]["mask"] == row["mask"] for r in reps)
    with open(out / "runs.csv", newline="") as fh:
        runs = list(csv.DictReader(fh))
    assert len(runs) == sum(len(r["categories"]) for r in reports.values())
    assert {r["job_id"] for r in runs} == set(job_dirs)
    csv_rows = list(csv.DictReader(open(out / "table2.csv", newline="")))
    assert [(r["variant"], r["dataset"]) for r in csv_rows] == \
        [(r["variant"], r["dataset"]) for r in table["rows"]]

    # a second run does nothing but the tables; an incomplete job is the only one run again
    stamps = {j: (out / "runs" / j / "report.json").stat().st_mtime_ns for j in job_dirs}
    redo = job_dirs[5]
    (out / "runs" / redo / "report.json").unlink()
    again = run_lasst("experiment", "run", experiment_file, "--out", out, "--quiet")
    assert again.returncode == 0, again.stderr
    assert "1 jobs run, 31 already finished, 0 failed" in again.stderr
    for j in job_dirs:
        if j != redo:
            assert (out / "runs" / j / "report.json").stat().st_mtime_ns == stamps[j], j
    assert (out / "runs" / redo / "report.json").is_file()
    table_again = json.loads((out / "table2.json").read_text())
    assert [r["job_ids"] for r in table_again["rows"]] == [r["job_ids"] for r in table["rows"]]


def test_bad_experiment_is_one_line_and_writes_nothing(experiment_file, tmp_path):
    text = experiment_file.read_text()
    cases = {
        'mask = "perfect"': ("[variants]\nbase = {}\nodd = { mask = \"perfect\" }\n",
                             "mask must be one of gt, predicted, none; got 'perfect'"),
        "absent category": (None, "category 'toilet' (33) is not in the scene"),
        "too many": ("", "the experiment expands to 32 jobs, more than the maximum of 10"),
    }
    for name, (extra, expected) in cases.items():
        bad = experiment_file.parent / f"bad-{abs(hash(name))}.toml"
        body = text if extra is not None else text.replace('wall = "brick wall"',
                                                           'toilet = "gold toilet"')
        bad.write_text(body + (extra or ""))
        out = tmp_path / f"out-{abs(hash(name))}"
        args = ["experiment", "run", bad, "--out", out]
        if name == "too many":
            args += ["--max-jobs", "10"]
        proc = run_lasst(*args)
        assert proc.returncode == 2, (name, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("lasst: error: "), (name, proc.stderr)
        assert expected in lines[0], (name, lines[0])
        assert not out.exists(), name


def test_submit_validates_first_and_reports_an_unreachable_service_in_one_line(experiment_file):
    # Against a real service: tests/server/test_experiments_serve.py. Here: a bad file fails
    # before any upload and a dead URL is one line.
    bad = experiment_file.parent / "submit-bad.toml"
    bad.write_text(experiment_file.read_text() + '[variants]\nbase = { colour = "red" }\n')
    proc = run_lasst("experiment", "submit", bad, "--url", "http://127.0.0.1:9")
    assert proc.returncode == 2 and "unknown setting 'colour'" in proc.stderr, proc.stderr
    proc = run_lasst("experiment", "submit", experiment_file, "--url", "http://127.0.0.1:9",
                     "--token", "t")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("lasst: error: cannot reach http://127.0.0.1:9/scenes")
