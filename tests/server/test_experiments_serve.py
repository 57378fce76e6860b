"""The whole protocol through `lasst serve`: `lasst experiment submit` sends three synthetic
rooms (two ScanNet, one SceneNN, one with predicted labels) x the default matrix x two seeds
with a saved tiny CLIP; the worker runs the 32 jobs; every Table 2 cell is checked against the
jobs' own reports; the study made from the experiment gets its pairs once however often it is
asked, simulated participants choose, and Table 1 has the experiment's shape and counts. The
same TOML through `lasst experiment run` gives the same Table 2 rows."""
from __future__ import annotations

import csv
import io
import json
import re
import shutil
import statistics
import subprocess
import sys
import time

import httpx
import pytest

from experiment_rooms import write_experiment
from lasst_server_testlib import REPO, cli_env
from test_serve import Serve

pytestmark = pytest.mark.slow
COMPARISONS = ["base vs sampling=text2mesh", "base vs mask=none", "base vs mask=predicted",
               "base vs regularization=rgb", "base vs regularization=none"]


def lasst(*args, env, timeout=600):
    return subprocess.run([sys.executable, "-m", "lasst", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, env=env)


@pytest.fixture(scope="module")
def env(tiny_clip, service_metadata):
    # threads as `lasst experiment run` picks them (0: all physical cores), so both compute alike
    return cli_env(tiny_clip, service_metadata, threads="0")


@pytest.fixture(scope="module")
def experiment_file(tmp_path_factory, tiny_clip):
    return write_experiment(tmp_path_factory.mktemp("experiment"), tiny_clip)


@pytest.fixture(scope="module")
def served(env, experiment_file, tmp_path_factory):
    """`lasst serve`, the experiment submitted with `lasst experiment submit` and run to the end;
    yields (serve, experiment as created, experiment finished, progress snapshots)."""
    data = tmp_path_factory.mktemp("data")
    s = Serve(data, env)
    s.data_dir = data
    try:
        proc = lasst("experiment", "submit", experiment_file, "--url", s.url, "--token", s.token,
                     "--json", env=env)
        assert proc.returncode == 0, proc.stderr
        created = json.loads(proc.stdout)
        seen = []
        deadline = time.monotonic() + 540
        while True:
            exp = s.client.get(f"/experiments/{created['id']}").json()
            seen.append(exp)
            if exp["status"] not in ("queued", "running"):
                break
            assert time.monotonic() < deadline, (exp, "".join(s.output[-40:]))
            time.sleep(0.5)
        yield s, created, exp, seen
    finally:
        s.stop()


def test_submitted_experiment_runs_and_reports_progress(served):
    s, created, exp, seen = served
    assert created["jobs"] == 32 and created["name"] == "three rooms"
    assert [(x["run"], x["variant"]) for x in created["skipped"]] == [(1, "mask=predicted"),
                                                                      (2, "mask=predicted")]
    assert exp["status"] == "succeeded", exp
    assert exp["counts"] == {"queued": 0, "running": 0, "succeeded": 32, "failed": 0,
                             "cancelled": 0}
    assert exp["failures"] == [] and exp["remaining_iterations"] == 0 and exp["eta_seconds"] == 0
    assert all(v["progress"] == 1.0 for v in exp["variants"])
    assert {v["variant"]: v["jobs"] for v in exp["variants"]} == {
        "base": 6, "sampling=text2mesh": 6, "mask=none": 6, "mask=predicted": 2,
        "regularization=rgb": 6, "regularization=none": 6}
    # while it ran: the time left from the service's one estimator, with its basis
    mid = [e for e in seen if e["status"] == "running" and e["counts"]["succeeded"] > 0]
    assert mid, "no progress snapshot while the experiment ran"
    assert any(e["remaining_iterations"] > 0 for e in mid)
    for e in mid:
        assert e["seconds_per_iteration"] > 0
        assert e["eta_seconds"] > 0 and e["eta_basis"].startswith(
            "Until the last of its jobs ends"), e
    assert any(0 < v["progress"] < 1 for e in mid for v in e["variants"])
    listed = s.client.get("/experiments").json()
    assert listed["total"] == 1 and listed["items"][0]["id"] == exp["id"]


def _eval(cat):
    return cat["clip_score_eval"] if "clip_score_eval" in cat else cat["clip_score"]


def test_table2_cells_are_the_jobs_own_reports(served):
    s, _, exp, _ = served
    base = f"/experiments/{exp['id']}"
    table = s.client.get(f"{base}/table2.json").json()
    assert table["failures"] == [] and len(table["skipped"]) == 2
    rows = {(r["variant"], r["dataset"]): r for r in table["rows"]}
    assert rows[("base", "all")]["n_runs"] == 6 and rows[("base", "scannet")]["n_runs"] == 4
    assert rows[("base", "scenenn")]["n_runs"] == 2
    assert ("mask=predicted", "scenenn") not in rows
    assert rows[("mask=predicted", "all")]["n_runs"] == 2
    cells = {c["job_id"]: c for c in exp["cells"]}
    scenes = {sc["id"]: sc for sc in s.client.get("/scenes").json()["items"]}
    reports = {}
    for job_id in cells:
        r = s.client.get(f"/jobs/{job_id}/report.json")
        assert r.status_code == 200
        reports[job_id] = r.json()
    for (variant, dataset), row in rows.items():
        ids = row["job_ids"]
        assert all(cells[j]["variant"] == variant for j in ids)
        assert all(dataset == "all" or scenes[cells[j]["scene_id"]]["dataset"] == dataset
                   for j in ids)
        reps = [reports[j] for j in ids]
        per_job = [statistics.fmean(_eval(c) for c in r["categories"]) for r in reps]
        cats = [c for r in reps for c in r["categories"]]
        assert row["n_runs"] == len(reps) and row["n_categories"] == len(cats)
        assert row["clip_score_eval_mean"] == pytest.approx(statistics.fmean(per_job), abs=1e-12)
        assert row["clip_score_eval_sd"] == pytest.approx(statistics.stdev(per_job), abs=1e-12)
        if all("clip_score_train" in c for c in cats):
            train = [statistics.fmean(c["clip_score_train"] for c in r["categories"]) for r in reps]
            assert row["clip_score_train_mean"] == pytest.approx(statistics.fmean(train), abs=1e-12)
        else:       # a report of a lasst that records one score only
            assert row["clip_score_train_mean"] is None
        opt = [c["optimize_seconds"] for c in cats]
        assert row["optimize_seconds_mean"] == pytest.approx(statistics.fmean(opt), abs=1e-12)
        assert row["optimize_seconds_sd"] == pytest.approx(statistics.stdev(opt), abs=1e-12)
        assert row["preprocess_seconds_mean"] == pytest.approx(
            statistics.fmean(c["preprocess_seconds"] for c in cats), abs=1e-12)
        assert row["device"] == ", ".join(sorted({r["device"] for r in reps}))
        assert all((r["settings"]["sampling"], r["settings"]["mask"],
                    r["settings"]["regularization"]) == (row["sampling"], row["mask"],
                                                         row["regularization"]) for r in reps)
    t2csv = list(csv.DictReader(io.StringIO(s.client.get(f"{base}/table2.csv").text)))
    assert [(r["variant"], r["dataset"]) for r in t2csv] == [
        (r["variant"], r["dataset"]) for r in table["rows"]]
    assert all(float(a["clip_score_eval_mean"]) == b["clip_score_eval_mean"]
               for a, b in zip(t2csv, table["rows"]))
    runs = list(csv.DictReader(io.StringIO(s.client.get(f"{base}/runs.csv").text)))
    assert len(runs) == sum(len(r["categories"]) for r in reports.values())
    assert {r["job_id"] for r in runs} == set(cells)
    for r in runs:
        cat = next(c for c in reports[r["job_id"]]["categories"] if c["name"] == r["category"])
        assert float(r["clip_score_eval"]) == _eval(cat)
        assert int(r["seed"]) == reports[r["job_id"]]["settings"]["seed"] == cells[r["job_id"]]["seed"]
    png = s.client.get(f"{base}/table2.png")
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG")


def test_same_request_reuses_every_succeeded_job(served):
    s, _, exp, _ = served
    before = s.client.get("/jobs", params={"limit": 1}).json()["total"]
    again = s.client.post("/experiments", json=exp["spec"])
    assert again.status_code == 202, again.text
    body = again.json()
    assert body["jobs"] == 32 and body["reused"] == 32 and body["status"] == "succeeded"
    assert {c["job_id"] for c in body["cells"]} == {c["job_id"] for c in exp["cells"]}
    assert s.client.get("/jobs", params={"limit": 1}).json()["total"] == before


def _trial(c, sid):
    r = c.get(f"/study/{sid}/trial")
    assert r.status_code == 200, r.text
    m = re.search(r'<script type="application/json" id="trial-config">(.*?)</script>', r.text, re.S)
    return json.loads(m.group(1)) if m else None


def _answer(base: str, study_id: str, side: str) -> int:
    """One participant answers every trial of the study on ``side``; returns how many."""
    answered = 0
    p = httpx.Client(base_url=base, timeout=30, follow_redirects=True)
    try:
        assert p.post(f"/study/{study_id}/consent", data={"pid": ""}).status_code == 200
        while True:
            cfg = _trial(p, study_id)
            if cfg is None:
                if f"/study/{study_id}/next" not in p.get(f"/study/{study_id}/trial").text:
                    return answered                             # the end page
                assert p.post(f"/study/{study_id}/next").status_code == 200
                continue
            r = p.post(f"/study/{study_id}/choice",
                       json={"trial": cfg["trial"], "side": side, "response_ms": 900})
            assert r.status_code == 201 and r.json()["duplicate"] is False, r.text
            answered += 1
    finally:
        p.close()


def test_study_from_experiment_pairs_once_and_table1(served):
    s, _, exp, _ = served
    c = s.client
    r = c.post(f"/experiments/{exp['id']}/study",
               json={"group_size": 13, "groups_per_participant": 2, "catch_trials": 0})
    assert r.status_code == 201, r.text
    study = r.json()
    assert [x["name"] for x in study["comparisons"]] == COMPARISONS
    per = {x["name"]: x["pairs"] for x in study["comparisons"]}
    # one pair per run and seed where the variant ran: 3 runs x 2 seeds, mask=predicted on one run
    assert per == {n: (2 if n == "base vs mask=predicted" else 6) for n in COMPARISONS}
    cells = {(x["run"], x["variant"], x["seed"]): x["job_id"] for x in exp["cells"]}
    for p in study["pairs"]:
        variant = p["comparison"].removeprefix("base vs ")
        (run, seed), = [(k[0], k[2]) for k, v in cells.items() if v == p["job_b"]]
        assert cells[(run, "base", seed)] == p["job_a"] and cells[(run, variant, seed)] == p["job_b"]
    again = c.post(f"/experiments/{exp['id']}/study")
    assert again.status_code == 200 and again.json()["id"] == study["id"]
    assert again.json()["pairs_added"] == {n: 0 for n in COMPARISONS}
    assert len(again.json()["pairs"]) == 26
    # the study room's own refresh does not add a pair of this experiment's jobs twice either
    c.post(f"/studies/{study['id']}/pairs/refresh")
    assert len({(p["job_a"], p["job_b"]) for p in c.get(f"/studies/{study['id']}").json()["pairs"]}
               ) == len(c.get(f"/studies/{study['id']}").json()["pairs"])

    # two participants answer every trial: the first always left, the second always right
    sid = study["id"]
    answered = sum(_answer(s.url, sid, side) for side in ("left", "right"))
    assert answered == 2 * 13 * 2
    res = c.get(f"/studies/{sid}/results").json()
    assert res["columns"] == ["scannet", "scenenn", "all"]
    assert [row["comparison"] for row in res["table"]] == COMPARISONS
    choices = list(csv.DictReader(io.StringIO(c.get(f"/studies/{sid}/choices.csv").text)))
    assert len(choices) == answered
    for row in res["table"]:
        mine = [ch for ch in choices if ch["comparison"] == row["comparison"]]
        assert row["cells"]["all"]["n"] == len(mine)
        assert row["cells"]["all"]["k"] == sum(int(ch["chose_a"]) for ch in mine)
        assert row["cells"]["scannet"]["n"] + row["cells"]["scenenn"]["n"] == len(mine)
        if row["comparison"] == "base vs mask=predicted":
            assert row["cells"]["scenenn"]["n"] == 0     # only room a has predicted labels
    assert sum(row["cells"]["all"]["n"] for row in res["table"]) == answered
    table1 = list(csv.reader(io.StringIO(c.get(f"/studies/{sid}/results.csv").text)))
    assert len(table1) == 1 + len(COMPARISONS) and table1[0][:3] == ["comparison", "setting_a",
                                                                     "setting_b"]
    png = c.get(f"/studies/{sid}/results.png")
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG")


def test_cli_run_gives_the_same_table2_rows(served, env, experiment_file, tmp_path):
    s, _, exp, _ = served
    service = s.client.get(f"/experiments/{exp['id']}/table2.json").json()
    out = tmp_path / "out"
    proc = lasst("experiment", "run", experiment_file, "--out", out, "--quiet", env=env)
    assert proc.returncode == 0, proc.stderr
    local = json.loads((out / "table2.json").read_text())
    assert len(local["rows"]) == len(service["rows"]) == 6 * 3 - 1
    measured = {"job_ids", "optimize_seconds_mean", "optimize_seconds_sd",
                "preprocess_seconds_mean"}
    for a, b in zip(local["rows"], service["rows"]):
        for key in set(a) - measured:
            if key.startswith("clip_score") and isinstance(a[key], float):
                assert b[key] == pytest.approx(a[key], rel=1e-6, abs=1e-9), (a["variant"], key)
            else:
                assert a[key] == b[key], (a["variant"], a["dataset"], key)
        assert len(a["job_ids"]) == len(b["job_ids"])
    assert local["skipped"] == service["skipped"]
    shutil.rmtree(out)


def _wait_final(s, experiment_id, timeout=180):
    deadline = time.monotonic() + timeout
    while True:
        exp = s.client.get(f"/experiments/{experiment_id}").json()
        if exp["status"] not in ("queued", "running"):
            return exp
        assert time.monotonic() < deadline, exp
        time.sleep(0.3)


def test_failed_job_reason_and_cancel_of_a_running_experiment(served, experiment_file):
    s, _, exp, _ = served
    c = s.client
    spec = exp["spec"]
    # a scene whose stored mesh is damaged after upload: its job fails, with a one-line reason
    rooms = experiment_file.parent
    mesh = rooms / "b" / "scene0012_00_vh_clean_2.ply"
    labels = rooms / "b" / "scene0012_00_vh_clean_2.labels.ply"
    scene = c.post("/scenes", data={"dataset": "scannet", "name": "broken"}, files={
        "mesh": (mesh.name, mesh.read_bytes()), "labels": (labels.name, labels.read_bytes())})
    assert scene.status_code == 201, scene.text
    stored = s.data_dir / "scenes" / scene.json()["id"] / "mesh.ply"
    assert stored.is_file()
    stored.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    body = dict(spec, name="broken", variants={"base": {}}, seeds=[0],
                runs=[{"scene_id": scene.json()["id"], "prompts": {"floor": "marble floor"}}])
    r = c.post("/experiments", json=body)
    assert r.status_code == 202, r.text
    broken = _wait_final(s, r.json()["id"])
    assert broken["status"] == "failed" and broken["counts"]["failed"] == 1
    (failure,) = broken["failures"]
    assert failure["job_id"] == broken["cells"][0]["job_id"] and failure["variant"] == "base"
    assert failure["reason"] and "\n" not in failure["reason"]
    job = c.get(f"/jobs/{failure['job_id']}").json()
    assert job["error"].startswith(failure["reason"])
    table = c.get(f"/experiments/{broken['id']}/table2.json").json()
    assert table["rows"] == [] and [f["job_id"] for f in table["failures"]] == [failure["job_id"]]

    # cancel while a job runs: the running one stops, the queued ones never start
    body = dict(spec, name="long", variants={"base": {}}, seeds=[10, 11, 12], iterations=400,
                runs=[spec["runs"][1]])
    r = c.post("/experiments", json=body)
    assert r.status_code == 202, r.text
    long_id = r.json()["id"]
    deadline = time.monotonic() + 120
    while not any(v["iterations_done"] > 0 for v in c.get(f"/experiments/{long_id}").json()[
            "variants"]):
        assert time.monotonic() < deadline
        time.sleep(0.2)
    r = c.post(f"/experiments/{long_id}/cancel")
    assert r.status_code == 202 and r.json()["cancel_requested"] is True
    final = _wait_final(s, long_id)
    assert final["status"] == "cancelled" and final["counts"]["cancelled"] == 3, final
