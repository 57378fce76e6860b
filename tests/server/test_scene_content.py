"""Scenes are content-addressed: the same upload again answers 200 with the scene stored the first
time (one row, one copy of the files), also when the copies arrive at once; another name, dataset
or labels choice is another scene. Through `lasst serve`: `lasst experiment submit` twice gives
one scene per room, and the second experiment reuses every job the first finished; `submit`
prints the experiment's page first and a summary (the whole answer with `--json`)."""
from __future__ import annotations

import json
import re
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from experiment_rooms import OPTIONS, _toml_value, write_rooms
from lasst_server_testlib import cli_env, distinct_copy
from test_experiments_serve import lasst
from test_serve import Serve


def _post(service, mesh: bytes, labels: bytes | None, **data) -> httpx.Response:
    files = {"mesh": ("room_vh_clean_2.ply", mesh)}
    if labels is not None:
        files["labels"] = ("room_vh_clean_2.labels.ply", labels)
    return service.client.post("/scenes", files=files, data={"dataset": "scannet", **data})


def _scene_dirs(service) -> set[str]:
    d = service.data_dir / "scenes"
    return {p.name for p in d.iterdir()} if d.exists() else set()


def test_the_same_upload_twice_is_one_scene(pg_service, scannet_pair):
    mesh, labels = (distinct_copy(scannet_pair[0].read_bytes()), scannet_pair[1].read_bytes())
    rows = pg_service.count_rows("scenes")
    first = _post(pg_service, mesh, labels)
    assert first.status_code == 201, first.text
    again = _post(pg_service, mesh, labels)
    assert again.status_code == 200, again.text
    assert again.json() == first.json()
    assert pg_service.count_rows("scenes") == rows + 1
    assert first.json()["id"] in _scene_dirs(pg_service)

    # Another name, dataset, labels choice or mesh byte: another scene.
    others = [_post(pg_service, mesh, labels, name="kitchen"),
              _post(pg_service, mesh, labels, dataset="other"),
              _post(pg_service, mesh, None),
              _post(pg_service, distinct_copy(mesh), labels)]
    assert [r.status_code for r in others] == [201] * 4, [r.text for r in others]
    ids = {first.json()["id"]} | {r.json()["id"] for r in others}
    assert len(ids) == 5 and pg_service.count_rows("scenes") == rows + 5
    # ... and each of those again is itself.
    assert _post(pg_service, mesh, labels, name="kitchen").json()["id"] == others[0].json()["id"]


def test_copies_arriving_at_once_are_one_scene(pg_service, scannet_pair):
    mesh, labels = (distinct_copy(scannet_pair[0].read_bytes()), scannet_pair[1].read_bytes())
    rows, dirs = pg_service.count_rows("scenes"), _scene_dirs(pg_service)
    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(lambda _: _post(pg_service, mesh, labels), range(4)))
    assert sorted(r.status_code for r in answers)[-1] <= 201, [r.text for r in answers]
    assert [r.status_code for r in answers].count(201) == 1, [r.status_code for r in answers]
    assert len({r.json()["id"] for r in answers}) == 1
    assert pg_service.count_rows("scenes") == rows + 1
    assert _scene_dirs(pg_service) - dirs == {answers[0].json()["id"]}   # no copy left behind


def _experiment_file(d, clip_dir) -> "Path":
    """Two rooms x (base, regularization=none) x one seed: four jobs of one iteration."""
    rooms = write_rooms(d)
    lines = ['name = "twice"', "seeds = [0]", "iterations = 1", f'clip = "{clip_dir}"',
             "", "[variants]", "base = {}", 'plain = { regularization = "none" }', "",
             "[options]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in OPTIONS.items()]
    for name in ("b", "c"):
        files = rooms[name]
        lines += ["", f"[scenes.{name}]", f'dataset = "{files["dataset"]}"']
        lines += [f'{role} = "{p.relative_to(d)}"' for role, p in files.items()
                  if role != "dataset"]
    lines += ["", "[[runs]]", 'scene = "b"', 'prompts = { floor = "marble floor" }',
              "", "[[runs]]", 'scene = "c"', 'prompts = { wall = "brick wall" }']
    path = d / "twice.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _wait_finished(serve, experiment_id: str, timeout: float = 300) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        exp = serve.client.get(f"/experiments/{experiment_id}").json()
        if exp["status"] not in ("queued", "running"):
            return exp
        assert time.monotonic() < deadline, (exp, "".join(serve.output[-30:]))
        time.sleep(0.3)


def test_submit_twice_reuses_every_finished_job(tiny_clip, service_metadata, tmp_path):
    env = cli_env(tiny_clip, service_metadata)
    toml = _experiment_file(tmp_path / "files", tiny_clip)
    s = Serve(tmp_path / "data", env)
    try:
        first = lasst("experiment", "submit", toml, "--url", s.url, "--token", s.token, env=env)
        assert first.returncode == 0, first.stderr
        lines = first.stdout.splitlines()
        m = re.fullmatch(re.escape(s.url) + r"/app/experiments/([0-9a-f-]{36})", lines[0])
        assert m, lines
        exp_id = m.group(1)
        assert len(lines) <= 6, lines                      # a summary, not the whole document
        assert f"experiment 'twice' ({exp_id}): 4 jobs, 0 reused" in lines[1], lines
        assert "b " in lines[-2] and "(uploaded)" in lines[-2], lines
        assert s.client.get(f"/app/experiments/{exp_id}", follow_redirects=False).status_code \
            in (200, 303)                                  # the page exists (sign-in first)
        done = _wait_finished(s, exp_id)
        assert done["counts"]["succeeded"] == 4, done
        scenes = s.client.get("/scenes").json()

        second = lasst("experiment", "submit", toml, "--url", s.url, "--token", s.token, "--json",
                       env=env)
        assert second.returncode == 0, second.stderr
        answer = json.loads(second.stdout)
        assert answer["id"] != exp_id
        finished = sum(1 for c in done["cells"] if c["status"] == "succeeded")
        assert answer["reused"] == finished == 4, answer
        assert all(c["reused"] for c in answer["cells"])
        assert {c["job_id"] for c in answer["cells"]} == {c["job_id"] for c in done["cells"]}
        assert f"{s.url}/app/experiments/{answer['id']}" in second.stderr
        again = s.client.get("/scenes").json()
        assert again["total"] == scenes["total"] == 2, again
        assert {x["id"] for x in again["items"]} == {x["id"] for x in scenes["items"]}
        assert s.client.get("/jobs").json()["total"] == 4
    finally:
        s.stop()
