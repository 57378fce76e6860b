"""`lasst stylize` as a user runs it: a real subprocess, real files, a saved tiny model."""

import json
import re
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lasst.cli import build_parser
from lasst.scene import load_scene, read_obj
from lasst.testing.synthetic import (make_open_room, make_room, write_obj_with_labels,
                             write_scannet_pair, write_single_ply)

QUICK = ["--iterations", "2", "--image-size", "64", "--max-views", "8", "--search-candidates",
         "40", "--search-image-size", "32", "--fourier-features", "16", "--mlp-width", "32"]


def run_lasst(*args, env=None, timeout=300):
    full_env = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "lasst", *map(str, args)],
                          capture_output=True, text=True, env=full_env, timeout=timeout)


@pytest.fixture(scope="module")
def room_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("room")
    room = make_room(seed=3)
    mesh, labels = write_scannet_pair(room, d)
    return room, mesh, labels, d


def test_help_documents_every_setting():
    import dataclasses
    from lasst.settings import StylizeSettings
    sub = build_parser()._subparsers._group_actions[0].choices["stylize"]
    text = sub.format_help()
    for f in dataclasses.fields(StylizeSettings):
        assert "--" + f.name.replace("_", "-") in text
    for flag in ("--prompt", "--labels", "--clip", "--config", "--output", "--style-image"):
        assert flag in text


@pytest.mark.slow  # 90k vertices through the CLI; the real-scan fidelity tests run in the default suite
def test_scannet_sized_room_end_to_end(tmp_path, tiny_clip_dir):
    """A ScanNet-sized single-sided room (~90k vertices / ~170k faces, walls facing in), tiny
    model, 20 iterations."""
    room = make_open_room(seed=0, target_vertices=90000)
    assert len(room.vertices) >= 85000 and len(room.faces) >= 165000
    mesh, _ = write_scannet_pair(room, tmp_path)
    out = tmp_path / "out"
    proc = run_lasst("stylize", mesh, "--prompt", "floor=wooden floor",
                     "--prompt", "fridge=steel refrigerator", "--clip", tiny_clip_dir,
                     "--iterations", "20", "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert "refrigerator (24)" in proc.stderr        # says what 'fridge' resolved to
    assert sorted(p.name for p in out.iterdir()) == ["after.png", "before.png", "report.json",
                                                     "scene.obj"]
    v, f, c = read_obj(out / "scene.obj")
    loaded = load_scene(mesh)
    assert len(v) == len(loaded.vertices)
    np.testing.assert_allclose(v, loaded.vertices, atol=1e-4)   # same order
    assert np.array_equal(f, loaded.faces)
    target = np.isin(loaded.labels, [2, 24])
    assert np.array_equal(np.round(c[~target] * 255), np.round(loaded.colors[~target] * 255))
    np.testing.assert_allclose(c[~target], loaded.colors[~target], atol=1e-6)
    for label in (2, 24):
        # 20 steps from a zero-initialised head move colours only a little, but well above
        # the OBJ's 8 significant digits
        m = loaded.labels == label
        assert np.abs(c[m] - loaded.colors[m]).max() > 1e-5
    report = json.loads((out / "report.json").read_text())
    assert [cat["name"] for cat in report["categories"]] == ["floor", "refrigerator"]
    assert all(cat["iterations"] == 20 for cat in report["categories"])
    assert report["model_id"] == str(tiny_clip_dir) and report["seed"] == 0


def test_no_model_reachable_fails_fast(room_files, tmp_path):
    room, mesh, labels, _ = room_files
    out = tmp_path / "out"
    env = {"HF_HOME": str(tmp_path / "hf"), "HF_ENDPOINT": "http://127.0.0.1:9",
           "LASST_CLIP_MODEL": ""}
    env_clean = {k: v for k, v in env.items()}
    proc = run_lasst("stylize", mesh, "--prompt", "floor=wooden floor", "-o", out,
                     env=env_clean, timeout=90)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "openai/clip-vit-base-patch32" in lines[0]
    assert "--clip" in lines[0] and "HF_HOME" in lines[0] and "HF_HUB_OFFLINE" in lines[0]
    assert not (out / "scene.obj").exists()


def _bad_inputs(room, mesh, d: Path):
    """(name, args) for each bad scene, label file or prompt `lasst stylize` refuses in one line."""
    cases = {}
    cases["missing file"] = [d / "nope.ply"]
    notmesh = d / "notes.ply"
    notmesh.write_text("these are my notes, not a mesh\n")
    cases["not a mesh"] = [notmesh]
    data = mesh.read_bytes()
    trunc = d / "trunc_vh_clean_2.ply"
    trunc.write_bytes(data[: len(data) // 2])
    cases["truncated ply"] = [trunc, "--labels", mesh.with_name(mesh.name.replace(
        ".ply", ".labels.ply"))]
    corrupt = d / "corrupt.ply"
    corrupt.write_bytes(data[:20] + b"\x00garbage\xff" + data[40:200])
    cases["corrupt ply"] = [corrupt]
    withfaces = write_single_ply(room, d / "withfaces.ply")
    import plyfile
    ply = plyfile.PlyData.read(str(withfaces))
    nofaces = d / "pointcloud.ply"
    plyfile.PlyData([ply["vertex"]], text=False).write(str(nofaces))
    cases["ply without faces"] = [nofaces]
    obj, _ = write_obj_with_labels(room, d / "objroom")
    short = d / "short_labels.txt"
    short.write_text("\n".join(map(str, room.labels[:-5])) + "\n")
    cases["label count"] = [obj, "--labels", short]
    cases["absent category"] = [mesh, "--prompt", "toilet=golden toilet"]
    cases["unknown category"] = [mesh, "--prompt", "spaceship=shiny"]
    nan_obj = d / "nan.obj"
    nan_obj.write_text("v 0 0 0 1 0 0\nv nan 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n")
    cases["nan coordinates"] = [nan_obj, "--labels", _labels(d, "nan", 3)]
    oob = d / "oob.obj"
    oob.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    cases["face out of range"] = [oob, "--labels", _labels(d, "oob", 3)]
    cases["empty prompt"] = [mesh, "--prompt", "floor="]
    return cases


def _labels(d, name, n):
    p = d / f"{name}_labels.txt"
    p.write_text("2\n" * n)
    return p


EXPECT = {
    "missing file": "not found",
    "not a mesh": "is not a PLY file (it does not start with a 'ply' header)",
    "truncated ply": "is not a readable PLY file (truncated or corrupt",
    "corrupt ply": "is not a readable PLY file (truncated or corrupt",
    "ply without faces": "face", "label count": "vertices", "absent category": "present:",
    "unknown category": "unknown category",
    "nan coordinates": "1 vertex has NaN or infinite coordinates",
    "face out of range": "face 1 uses vertex index 7, but the file defines only 3 vertices",
    "empty prompt": "the prompt for 'floor' is empty",
}


def test_every_bad_input_is_one_clear_line(room_files, tiny_clip_dir, tmp_path):
    room, mesh, labels, d = room_files
    failures = []
    for name, scene_args in _bad_inputs(room, mesh, tmp_path).items():
        out = tmp_path / f"out_{name.replace(' ', '_')}"
        args = ["stylize", *scene_args]
        if "--prompt" not in args:
            args += ["--prompt", "floor=wooden floor"]
        proc = run_lasst(*args, "--clip", tiny_clip_dir, *QUICK, "-o", out, timeout=120)
        lines = proc.stderr.strip().splitlines()
        ok = (proc.returncode != 0 and len(lines) == 1 and lines[0].startswith("lasst: error:")
              and EXPECT[name].lower() in lines[0].lower() and not (out / "scene.obj").exists()
              and "Traceback" not in proc.stderr)
        if not ok:
            failures.append(f"{name}: rc={proc.returncode} stderr={proc.stderr!r}")
    assert not failures, "\n".join(failures)


def test_mesh_without_colours_warns_and_styles_from_grey(tmp_path, tiny_clip_dir):
    room = make_room(seed=1)
    obj, lab = write_obj_with_labels(room, tmp_path, colours=False)
    out = tmp_path / "out"
    proc = run_lasst("stylize", obj, "--labels", lab, "--prompt", "floor=wooden floor",
                     "--clip", tiny_clip_dir, *QUICK, "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert "grey 0.5" in proc.stderr
    _, _, c = read_obj(out / "scene.obj")
    assert np.all(c[room.labels != 2] == 0.5)


def test_config_file_and_override(room_files, tiny_clip_dir, tmp_path):
    room, mesh, labels, d = room_files
    cfg = tmp_path / "run.toml"
    cfg.write_text('[stylize]\niterations = 1\nregularization = "rgb"\nseed = 5\n')
    out = tmp_path / "out"
    proc = run_lasst("stylize", mesh, "--prompt", "2=marble floor", "--clip", tiny_clip_dir,
                     "--config", cfg, *QUICK, "--seed", "7", "-o", out)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "report.json").read_text())
    s = report["settings"]
    assert (s["regularization"], s["seed"], s["iterations"]) == ("rgb", 7, 2)
    assert "iteration 2/2" in proc.stderr           # plain log lines when not on a terminal
    assert re.search(r"iteration 2/2, loss [-\d.]+, about \d+ s left", proc.stderr), proc.stderr


def test_the_progress_bar_spans_the_run_with_its_time_left(capsys, monkeypatch):
    """On a terminal: one bar over every category's iterations, tqdm's time left on it."""
    from types import SimpleNamespace

    from lasst import cli

    progress = cli._Progress(quiet=False)
    progress.tty = True
    for k, name in enumerate(("floor", "wall")):
        progress(SimpleNamespace(iteration=0, phase="searching views", category_name=name))
        for it in range(1, 4):
            progress(SimpleNamespace(iteration=it, iterations=3, category_index=k,
                                     category_count=2, category_name=name, loss=0.5,
                                     phase="optimising"))
    err = capsys.readouterr().err
    assert "6/6" in err and "[2/2] wall" in err and "<" in err, err  # tqdm's "elapsed<left"
    assert "3/3" not in err, "a bar per category"
