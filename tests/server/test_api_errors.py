"""Auth, bad uploads and bad jobs: 4xx JSON, and nothing left behind (no row, no file)."""
from __future__ import annotations

import json
import uuid

import httpx
import numpy as np
import pytest


def test_token_required(pg_service):
    bare = httpx.Client(base_url=pg_service.base_url, timeout=10)
    for method, path in (("GET", "/scenes"), ("GET", "/jobs"), ("POST", "/jobs"),
                         ("GET", f"/jobs/{uuid.uuid4()}"), ("POST", "/scenes")):
        r = bare.request(method, path)
        assert r.status_code == 401, (method, path, r.text)
        assert "token" in r.json()["detail"]
        assert r.headers["www-authenticate"] == "Bearer"
    r = bare.get("/scenes", headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 401
    r = bare.get("/scenes", headers={"Authorization": f"Basic {pg_service.token}"})
    assert r.status_code == 401
    assert bare.get("/healthz").status_code == 200
    health = bare.get("/healthz").json()
    assert health["database"]["ok"] and health["broker"]["ok"] and health["storage"]["ok"]
    assert bare.get("/docs").status_code == 200
    spec = bare.get("/openapi.json").json()
    assert "/jobs/{job_id}/result.obj" in spec["paths"]
    assert "multipart/form-data" in spec["paths"]["/scenes"]["post"]["requestBody"]["content"]
    bare.close()


@pytest.fixture()
def nothing_left(pg_service):
    rows = pg_service.count_rows("scenes")
    files = set(pg_service.stored_files())
    yield
    assert pg_service.count_rows("scenes") == rows, "a failed upload left a row"
    assert set(pg_service.stored_files()) == files, "a failed upload left a file"


def _post(pg_service, files, data=None):
    return pg_service.client.post("/scenes", files=files, data=data or {"dataset": "other"})


def _expect(r: httpx.Response, code: int, *words: str) -> None:
    assert r.status_code == code, r.text
    assert r.headers["content-type"].startswith("application/json")
    detail = r.json()["detail"]
    assert isinstance(detail, str) and detail
    for w in words:
        assert w.lower() in detail.lower(), detail


def test_not_a_mesh(pg_service, nothing_left):
    r = _post(pg_service, {"mesh": ("room.ply", b"hello, I am not a mesh\n" * 20)})
    _expect(r, 422, "ply")
    r = _post(pg_service, {"mesh": ("notes.txt", b"\x00\x01\x02 binary junk" * 50)})
    _expect(r, 422)
    assert "staging" not in r.json()["detail"]


def test_truncated_ply(pg_service, scannet_pair, nothing_left):
    mesh, labels = scannet_pair
    data = mesh.read_bytes()
    r = _post(pg_service, {"mesh": (mesh.name, data[: len(data) // 2]),
                           "labels": (labels.name, labels.read_bytes())})
    _expect(r, 422)
    assert mesh.name in r.json()["detail"]


def test_labels_of_wrong_length(pg_service, scannet_pair, room, nothing_left):
    mesh, _ = scannet_pair
    text = "\n".join(str(int(x)) for x in room.labels[:-7]).encode()
    r = _post(pg_service, {"mesh": (mesh.name, mesh.read_bytes()), "labels": ("labels.txt", text)})
    _expect(r, 422)
    # Predicted labels are validated the same way.
    r = _post(pg_service, {"mesh": (mesh.name, mesh.read_bytes()),
                           "predicted_labels": ("pred.txt", text)})
    _expect(r, 422)


def test_over_the_cap(pg_service, nothing_left):
    big = b"ply\n" + b"0" * (1024 * 1024 + 10)  # the test service allows 1 MB
    r = _post(pg_service, {"mesh": ("big.ply", big)})
    _expect(r, 413, "limit")

    # Without Content-Length (chunked): the cap applies while streaming.
    boundary = "lasstboundary"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"mesh\"; filename=\"big.ply\"\r\n"
            "Content-Type: application/octet-stream\r\n\r\n").encode()
    tail = f"\r\n--{boundary}--\r\n".encode()

    def chunks():
        yield head
        for _ in range(40):
            yield b"1" * 65536
        yield tail

    r = pg_service.client.post("/scenes", content=chunks(),
                               headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
    _expect(r, 413, "limit")


def test_malformed_requests(pg_service, scannet_pair, nothing_left):
    mesh, labels = scannet_pair
    r = _post(pg_service, {"labels": (labels.name, labels.read_bytes())})
    _expect(r, 422, "mesh")
    r = _post(pg_service, {"mesh": (mesh.name, mesh.read_bytes()), "script": ("x.sh", b"rm -rf /")})
    _expect(r, 422, "unknown field")
    r = _post(pg_service, {"mesh": (mesh.name, mesh.read_bytes())}, data={"dataset": "imagenet"})
    _expect(r, 422, "dataset")
    r = pg_service.client.post("/scenes", json={"mesh": "x"})
    _expect(r, 415)


@pytest.fixture(scope="module")
def scene_id(pg_service, scannet_pair):
    mesh, labels = scannet_pair
    r = pg_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.mark.parametrize(
    "change, code, words",
    [
        ({"prompts": {"flor": "wooden floor"}}, 422, ["unknown category", "floor"]),
        ({"prompts": {"toilet": "golden toilet"}}, 422, ["not in this scene", "floor ("]),
        ({"prompts": {"floor": "   "}}, 422, ["empty"]),
        ({"prompts": {}}, 422, ["prompts"]),
        ({"prompts": {"floor": "image:/etc/passwd"}}, 422, ["style-image"]),
        ({"prompts": {"floor": "a", "2": "b"}}, 422, ["more than one prompt"]),
        ({"prompts": {"": "wooden floor"}}, 422, ["category name is empty"]),
        ({"prompts": {"0": "nothing"}}, 422, ["unlabelled"]),
        ({"sampling": "random"}, 422, ["sampling"]),
        ({"mask": "predicted"}, 422, ["predicted labels"]),
        ({"iterations": 10**6}, 422, ["iterations must be between 1 and 100000"]),
        ({"iterations": 6000}, 422, ["at most 5000"]),
        ({"options": {"device": "cuda"}}, 422, ["server"]),
        ({"options": {"image_size": 0}}, 422, ["image_size"]),
        ({"options": {"no_such_setting": 1}}, 422, ["unknown setting"]),
        ({"options": {"fourier_features": 1e9}}, 422, ["fourier_features", "between 1 and 4096"]),
        ({"options": {"n_augs": 1e6}}, 422, ["n_augs", "between 1 and 32"]),
        ({"options": {"search_candidates": 1e9}}, 422, ["search_candidates", "between"]),
        ({"options": {"n_views": 1e5}}, 422, ["n_views", "between 1 and 64"]),
        ({"options": {"mlp_width": 1e7}}, 422, ["mlp_width", "between 1 and 4096"]),
        ({"options": {"text_template": "{} {}"}}, 422, ["text_template", "exactly once"]),
        ({"options": {"n_views": 64, "n_augs": 16}}, 422, ["LASST_MAX_JOB_MEMORY_MB"]),
        ({"options": {"image_size": 4096}}, 422, ["image_size", "between 1 and 1024"]),
        ({"options": {"k" * (1024 * 1024): 1}}, 422, ["longer than 64"]),
        ({"prompts": {"floor": "wooden \ud800 floor"}}, 422, ["lone surrogate"]),
        ({"forbidden": ["human\x00face"]}, 422, ["NUL"]),
        ({"scene_id": "a\x00b"}, 422, ["scene_id", "NUL"]),
        ({"scene_id": str(uuid.uuid4())}, 404, ["not found"]),
    ],
)
def test_bad_jobs(pg_service, scene_id, change, code, words):
    before = pg_service.count_rows("jobs")
    body = {"scene_id": scene_id, "prompts": {"floor": "wooden floor"}, "iterations": 3}
    body.update(change)
    # json.dumps escapes lone surrogates as \\udxxx, as a hostile client would send them.
    r = pg_service.client.post("/jobs", content=json.dumps(body),
                               headers={"Content-Type": "application/json"})
    _expect(r, code, *words)
    assert pg_service.count_rows("jobs") == before


def test_malformed_json_and_short_quotes(pg_service, scene_id):
    before = pg_service.count_rows("jobs")
    r = pg_service.client.post("/jobs", content=b'{"scene_id": "x", "prompts": ',
                               headers={"Content-Type": "application/json"})
    _expect(r, 422, "not valid JSON", "character")
    assert not r.json()["detail"][:3].isdigit()
    big = "k" * (1024 * 1024)
    r = pg_service.client.post("/jobs", json={"scene_id": scene_id, "prompts": {"floor": "x"},
                                              "options": {big: 1}})
    _expect(r, 422)
    assert len(r.json()["detail"]) < 300
    assert pg_service.count_rows("jobs") == before


def test_bad_dataset_and_long_name_differ(pg_service, scannet_pair, nothing_left):
    mesh, _ = scannet_pair
    r1 = _post(pg_service, {"mesh": (mesh.name, mesh.read_bytes())}, data={"dataset": "imagenet"})
    _expect(r1, 422, "dataset must be one of", "imagenet")
    r2 = _post(pg_service, {"mesh": (mesh.name, mesh.read_bytes())},
               data={"dataset": "scannet", "name": "n" * 300})
    _expect(r2, 422, "name", "longer than 255")
    assert "dataset" not in r2.json()["detail"]
    assert len(r2.json()["detail"]) < 200


def test_unknown_ids(pg_service):
    for path in (f"/scenes/{uuid.uuid4()}", f"/jobs/{uuid.uuid4()}", f"/jobs/{uuid.uuid4()}/result.obj"):
        _expect(pg_service.client.get(path), 404, "not found")
    _expect(pg_service.client.post(f"/jobs/{uuid.uuid4()}/cancel"), 404, "not found")
    _expect(pg_service.client.get("/jobs", params={"status": "exploded"}), 422, "status")


def test_predicted_labels_scene(pg_service, scannet_pair, room):
    mesh, labels = scannet_pair
    pred = room.labels.copy()
    pred[pred == 6] = 5  # the "network" calls the sofa a chair
    text = "\n".join(str(int(x)) for x in pred).encode()
    r = _post(pg_service, {"mesh": (mesh.name, mesh.read_bytes()),
                           "labels": (labels.name, labels.read_bytes()),
                           "predicted_labels": ("pred.txt", text)})
    assert r.status_code == 201, r.text
    scene = r.json()
    assert scene["has_predicted_labels"]
    names = {c["name"] for c in scene["predicted_categories"]}
    assert "sofa" not in names and "chair" in names
    assert "sofa" in {c["name"] for c in scene["categories"]}
    # A prompt for the sofa is fine with the ground truth, refused with the predicted labels.
    bad = pg_service.client.post("/jobs", json={"scene_id": scene["id"], "prompts": {"sofa": "red sofa"},
                                                "mask": "predicted", "iterations": 2})
    _expect(bad, 422, "predicted labels")
    assert np.count_nonzero(pred == 5) == {c["name"]: c["vertices"] for c in scene["predicted_categories"]}["chair"]


def test_idempotency_key_under_concurrent_retries(pg_service, scene_id):
    from concurrent.futures import ThreadPoolExecutor

    key = f"concurrent-{uuid.uuid4()}"
    body = {"scene_id": scene_id, "prompts": {"floor": "wooden floor"}, "iterations": 3}
    before = pg_service.count_rows("jobs")

    def post(_):
        with httpx.Client(base_url=pg_service.base_url, timeout=30,
                          headers={"Authorization": f"Bearer {pg_service.token}",
                                   "Idempotency-Key": key}) as c:
            return c.post("/jobs", json=body)

    with ThreadPoolExecutor(6) as pool:
        answers = list(pool.map(post, range(6)))
    assert all(r.status_code == 202 for r in answers), [r.text for r in answers]
    assert len({r.json()["id"] for r in answers}) == 1
    assert pg_service.count_rows("jobs") == before + 1
    # Leave nothing for the workers of later tests.
    job_id = answers[0].json()["id"]
    assert pg_service.client.post(f"/jobs/{job_id}/cancel").json()["status"] == "cancelled"
