"""Uploads that decode to far more than they weigh are read in a child process, never in the
API's heap: each bomb of the hostile corpus is uploaded while the API's memory is sampled, and
the API grows by less than ``API_GROWTH_BOUND_MB`` whatever the file decodes to (a refusal names
the budget or the limit and its figure; nothing is left behind)."""
from __future__ import annotations

import importlib.util
import threading
import time
from pathlib import Path

import httpx
import pytest

from lasst_server_testlib import TOKEN, start_api, stop_proc

#: What one upload may grow the API's resident memory by (streaming, hashing, the row).
API_GROWTH_BOUND_MB = 64


def _budget_files():
    path = Path(__file__).resolve().parents[1] / "lasst" / "test_scene_budgets.py"
    spec = importlib.util.spec_from_file_location("scene_budget_files", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for process {pid}")


@pytest.fixture()
def roomy_api(pg_service, tmp_path):
    """A second API on the same database whose uploads may be 64 MB, with a child read limit
    of 700 MiB (the default is 4096): the test reads its memory."""
    env = dict(pg_service.env, LASST_MAX_UPLOAD_MB="64", LASST_UPLOAD_MEMORY_MB="700")
    proc, url = start_api(env, tmp_path / "api.log")
    try:
        yield proc, url, pg_service
    finally:
        stop_proc(proc)


@pytest.fixture(scope="module")
def bombs(tmp_path_factory) -> list[tuple[Path, int, list[str]]]:
    """(file, expected status, words of the answer) of every bomb of the corpus."""
    tmp_path = tmp_path_factory.mktemp("bombs")
    from lasst.scene import write_obj
    from lasst.testing.synthetic import make_room

    files = _budget_files()
    room = make_room(seed=4, target_vertices=130_000)
    big_obj = tmp_path / "big-room.obj"
    write_obj(big_obj, room.vertices, room.faces, room.colors)
    return [
        (files.index_bomb_glb(tmp_path / "indices.glb"), 422,
         ["10,000,000 faces", "LASST_MAX_SCENE_FACES"]),
        (files.wide_line_obj(tmp_path / "wide.obj"), 422, ["2,500 numbers"]),
        # 3.9 M vertices: under every budget, but more than the child may hold
        (files.instanced_glb(tmp_path / "instances.glb", 5000, grid=28), 413,
         ["700 MiB", "LASST_UPLOAD_MEMORY_MB"]),
        (files.draco_glb(tmp_path / "draco.glb"), 422, ["KHR_draco_mesh_compression"]),
        (big_obj, 201, []),  # 14 MB: stored, read in the child
    ]


def _post_sampled(proc, client, path_, **files_and_data):
    """(answer, the API's resident-memory growth in MB) of one POST while sampling every 5 ms."""
    before = _rss_kb(proc.pid)
    peak, stop = [before], threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _rss_kb(proc.pid))
            time.sleep(0.005)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        r = client.post(path_, **files_and_data)
    finally:
        stop.set()
        sampler.join()
    return r, (peak[0] - before) / 1024


def _warm_client(url: str, tmp_path: Path) -> tuple[httpx.Client, dict]:
    """A client, and a small scene uploaded so the fork server and the routes are up."""
    client = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"},
                          timeout=300)
    client.get("/scenes")
    small = _budget_files().instanced_glb(tmp_path / "one.glb", 1, grid=4)
    r = client.post("/scenes", files={"mesh": ("one.glb", small.read_bytes())})
    assert r.status_code in (200, 201), r.text
    return client, r.json()


def _upload_each(roomy_api, bombs, tmp_path, as_result: bool) -> None:
    """Upload every bomb (as a scene, or as a result of a small stored scene) while sampling
    the API's memory: each gets its status and words, and the API grows by under the bound."""
    proc, url, service = roomy_api
    client, scene = _warm_client(url, tmp_path)
    report = []
    try:
        for path, status, words in bombs:
            files = {"files": {"mesh": (path.name, path.read_bytes())}}
            if as_result:
                files["data"] = {"method": "bomb", "prompts": '{"floor": "wooden floor"}'}
                # the big room is read whole and found not to be the scene's room
                status, words = (422, ["not this scene's room"]) if status == 201 else (
                    status, words)
            where = f"/scenes/{scene['id']}/results" if as_result else "/scenes"
            r, growth = _post_sampled(proc, client, where, **files)
            report.append(f"{where} {path.name} ({path.stat().st_size:,} bytes): "
                          f"{r.status_code}, API growth {growth:.1f} MB")
            assert r.status_code == status, (path.name, r.status_code, r.text[:300])
            for w in words:
                assert w in r.json()["detail"], (path.name, r.json()["detail"])
            assert growth < API_GROWTH_BOUND_MB, report[-1]
    finally:
        client.close()
        print("\n".join(report))
    assert not list((service.data_dir / "uploads").glob("staging-*/*"))


def test_each_bomb_leaves_the_api_memory_flat(roomy_api, bombs, tmp_path):
    _upload_each(roomy_api, bombs, tmp_path, as_result=False)


def test_each_bomb_as_a_result_leaves_the_api_memory_flat(roomy_api, bombs, tmp_path):
    """A result made elsewhere is read in the child too: the same bombs uploaded as results of
    a stored scene are refused (or found not to be its room) without the API growing."""
    _upload_each(roomy_api, bombs, tmp_path, as_result=True)
