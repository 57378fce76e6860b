"""A cancel or a DELETE acts within seconds in every phase, in the solo pool of ``lasst serve``'s
worker too: a job on the real ScanNet scan scene0470_00 (87k vertices) is cancelled while it
searches views and ends within 10 s; a job deleted during its view search frees the worker for
the next job within 10 s; on PostgreSQL + Redis and on SQLite with its broker."""
from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

from lasst_server_testlib import FAST_OPTIONS, REPO, TOKEN, Worker, start_api, stop_proc

SCAN = REPO.parent / "shared" / "scans" / "scene0470_00"
#: A search that keeps almost no candidate: it runs for minutes unless stopped.
LONG_SEARCH = {**FAST_OPTIONS, "ratio_min": 0.97, "ratio_max": 0.99, "max_views": 100,
               "search_candidates": 1000, "min_views": 3}
BOUND_S = 10.0


@pytest.fixture(params=["postgresql", "sqlite"])
def scan_service(request, tmp_path):
    """An API taking the scan's 2.7 MB upload and one solo worker, on each backend."""
    base = request.getfixturevalue("pg_service" if request.param == "postgresql"
                                   else "sqlite_service")
    env = dict(base.env, LASST_MAX_UPLOAD_MB="16")
    proc, url = start_api(env, tmp_path / "api.log")
    worker = Worker(env, tmp_path / "worker.log").start()
    client = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60)
    try:
        yield client, tmp_path / "worker.log"
    finally:
        client.close()
        worker.stop()
        stop_proc(proc)


def _scan_scene(client: httpx.Client) -> str:
    mesh = SCAN / "scene0470_00_vh_clean_2.ply"
    labels = SCAN / "scene0470_00_vh_clean_2.labels.ply"
    r = client.post("/scenes", files={"mesh": (mesh.name, mesh.read_bytes()),
                                      "labels": (labels.name, labels.read_bytes())},
                    data={"dataset": "scannet"})
    assert r.status_code in (200, 201), r.text
    return r.json()["id"]


def _job(client: httpx.Client, scene: str, options: dict, iterations: int = 50) -> str:
    r = client.post("/jobs", json={"scene_id": scene, "prompts": {"floor": "a wooden floor"},
                                   "iterations": iterations, "seed": 1, "options": options})
    assert r.status_code in (201, 202), r.text
    return r.json()["id"]


def _wait(client: httpx.Client, job: str, until, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        r = client.get(f"/jobs/{job}")
        body = r.json() if r.status_code == 200 else {"status": "gone", "code": r.status_code}
        if until(body):
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.1)


def _searching(body: dict) -> bool:
    assert body["status"] in ("queued", "running"), body
    return body["status"] == "running" and body.get("phase") == "searching views"


def test_a_cancel_during_the_view_search_of_a_real_scan_ends_it_within_10_s(scan_service):
    client, worker_log = scan_service
    scene = _scan_scene(client)
    job = _job(client, scene, LONG_SEARCH)
    _wait(client, job, _searching, 240)
    time.sleep(1.0)  # well inside the search
    asked = time.monotonic()
    assert client.post(f"/jobs/{job}/cancel").status_code in (200, 202)
    body = _wait(client, job, lambda b: b["status"] in ("cancelled", "failed", "succeeded"),
                 BOUND_S + 20)
    # the worker's own line when it stopped (the row says cancelled at once, on request)
    deadline = asked + BOUND_S
    while f"job {job}: cancelled" not in worker_log.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    took = time.monotonic() - asked
    print(f"cancelled during the view search of scene0470_00: ended after {took:.1f} s")
    assert body["status"] == "cancelled", body
    assert f"job {job}: cancelled" in worker_log.read_text(), "the run did not stop"
    assert took < BOUND_S, f"the run went on for {took:.1f} s after the cancel"


@pytest.mark.slow  # the cancel above covers the mechanism in the default suite
def test_a_job_deleted_during_its_view_search_frees_the_worker_within_10_s(scan_service):
    client, worker_log = scan_service
    scene = _scan_scene(client)
    doomed = _job(client, scene, LONG_SEARCH)
    _wait(client, doomed, _searching, 240)
    nxt = _job(client, scene, {**FAST_OPTIONS, "sampling": "text2mesh"}, iterations=1)
    asked = time.monotonic()
    assert client.delete(f"/jobs/{doomed}").status_code == 204
    _wait(client, nxt, lambda b: b["status"] != "queued", BOUND_S + 20)
    took = time.monotonic() - asked
    print(f"deleted during the view search: the next job started after {took:.1f} s")
    assert took < BOUND_S, f"the next job waited {took:.1f} s"
    assert client.get(f"/jobs/{doomed}").status_code == 404
