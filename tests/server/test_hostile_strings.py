"""Every string field of the API, given each hostile string, on PostgreSQL and on SQLite: a clean
422 quoting at most a short prefix, nothing stored, and the listings still answer."""
from __future__ import annotations

import json

import pytest

LONG = "x" * (1024 * 1024)
#: name -> a JSON-encodable hostile value (json.dumps escapes the surrogates as \\udxxx).
HOSTILE = {
    "lone surrogate": "wooden \ud800 floor",
    "low surrogate": "\udfff",
    "NUL": "wooden\x00floor",
    "1 MB": LONG,
}
BASE = {"prompts": {"floor": "wooden floor"}, "iterations": 2}


@pytest.fixture()
def scene(any_service, scannet_pair):
    mesh, labels = scannet_pair
    r = any_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _job_bodies(scene_id: str, value: str):
    """(field, body): the hostile value in each string field of ``POST /jobs``."""
    yield "scene_id", {**BASE, "scene_id": value}
    yield "prompt category", {**BASE, "scene_id": scene_id, "prompts": {value: "wooden floor"}}
    yield "prompt text", {**BASE, "scene_id": scene_id, "prompts": {"floor": value}}
    yield "forbidden", {**BASE, "scene_id": scene_id, "forbidden": ["lighting", value]}
    yield "option key", {**BASE, "scene_id": scene_id, "options": {value: 1}}
    yield "option value", {**BASE, "scene_id": scene_id, "options": {"text_template": value + " {}"}}


def _clean_refusal(r, what: str) -> None:
    assert 400 <= r.status_code < 500, (what, r.status_code, r.text[:300])
    detail = r.json()["detail"]
    assert isinstance(detail, str) and detail
    assert len(detail) < 400, (what, len(detail), detail[:200])


def _still_answers(service) -> None:
    assert service.client.get("/jobs").status_code == 200
    assert service.client.get("/scenes").status_code == 200


@pytest.mark.parametrize("kind", list(HOSTILE))
def test_hostile_strings_in_job_fields(any_service, scene, kind):
    value = HOSTILE[kind]
    jobs = any_service.count_rows("jobs")
    for field, body in _job_bodies(scene, value):
        r = any_service.client.post("/jobs", content=json.dumps(body),
                                    headers={"Content-Type": "application/json"})
        _clean_refusal(r, f"{kind} in {field}")
        assert r.status_code == 422, (field, r.text[:200])
        assert any_service.count_rows("jobs") == jobs, f"{kind} in {field} stored a job"
    _still_answers(any_service)


def test_hostile_idempotency_keys(any_service, scene):
    jobs = any_service.count_rows("jobs")
    body = {**BASE, "scene_id": scene}
    for key in ("k" * 300, b"caf\xc3\xa9 " + b"k" * 300):
        r = any_service.client.post("/jobs", json=body, headers={"Idempotency-Key": key})
        _clean_refusal(r, "Idempotency-Key")
        assert r.status_code == 422 and "Idempotency-Key" in r.json()["detail"]
    assert any_service.count_rows("jobs") == jobs


@pytest.mark.parametrize("path", [
    "/jobs/a%00b", "/jobs/a%00b/cancel", "/jobs/a%00b/result.obj", "/scenes/a%00b",
    "/jobs/" + "j" * 5000, "/scenes/" + "s" * 5000, "/jobs/%ED%A0%80",
])
def test_hostile_path_ids(any_service, path):
    method = "POST" if path.endswith("/cancel") else "GET"
    r = any_service.client.request(method, path)
    _clean_refusal(r, path[:40])
    assert r.status_code in (404, 422), r.text[:200]
    r = any_service.client.request("DELETE", path.removesuffix("/cancel"))
    if "%00" in path or "%ED" in path or len(path) > 1000:
        _clean_refusal(r, "DELETE " + path[:40])
    else:  # a valid id of no job: deleting it is a no-op (204), as for a deleted one
        assert r.status_code in (204, 405), r.text[:200]
    r = any_service.client.get("/jobs", params={"scene_id": "a\x00b"})
    _clean_refusal(r, "scene_id filter")
    _still_answers(any_service)


@pytest.mark.parametrize("name, words", [
    (b"room\x00one", ["NUL"]),
    (b"room \xed\xa0\x80", ["UTF-8"]),
    (b"room \xff\xfe", ["UTF-8"]),
    (b"n" * 300, ["longer than 255"]),
])
def test_hostile_scene_names(any_service, scannet_pair, name, words):
    mesh, labels = scannet_pair
    scenes = any_service.count_rows("scenes")
    files = set(any_service.stored_files())
    r = any_service.client.post("/scenes", files={"mesh": (mesh.name, mesh.read_bytes())},
                                data={"dataset": "scannet", "name": name})
    _clean_refusal(r, repr(name[:20]))
    assert r.status_code == 422
    for w in words:
        assert w in r.json()["detail"], r.json()["detail"]
    assert any_service.count_rows("scenes") == scenes
    assert set(any_service.stored_files()) == files
    _still_answers(any_service)


def test_nul_in_an_upload_file_name_is_dropped(any_service, scannet_pair):
    mesh, labels = scannet_pair
    r = any_service.client.post("/scenes", files={"mesh": ("room\x00.ply", mesh.read_bytes())},
                                data={"dataset": "scannet"})
    assert r.status_code == 201, r.text
    assert "\x00" not in r.json()["name"]
    _still_answers(any_service)
