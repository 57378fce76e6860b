"""Hostile requests that once poisoned the service, cost memory before the token check or deleted
what they should not: each gets a clear 4xx on PostgreSQL and on SQLite, leaves no row and no
file, and ``GET /jobs`` still answers 200 afterwards."""
from __future__ import annotations

import datetime as dt
import http.client
import json
import select
import socket
import threading
import time
import uuid
from urllib.parse import urlsplit

import httpx
import pytest
import sqlalchemy as sa

from lasst_server_testlib import start_api, stop_proc

TABLES = ("scenes", "jobs", "experiments", "experiment_jobs", "studies")


@pytest.fixture()
def scene(any_service, scannet_pair):
    mesh, labels = scannet_pair
    r = any_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _rows(service) -> dict[str, int]:
    return {t: service.count_rows(t) for t in TABLES}


def _one_sentence(r, *codes: int) -> str:
    assert r.status_code in codes, (r.status_code, r.text[:300])
    detail = r.json()["detail"]
    assert isinstance(detail, str) and 0 < len(detail) < 400, detail
    return detail


def _still_answers(service) -> None:
    for path in ("/jobs", "/scenes", "/experiments", "/studies"):
        r = service.client.get(path)
        assert r.status_code == 200, (path, r.text[:300])


def _post_json(service, path: str, body) -> httpx.Response:
    # json.dumps escapes lone surrogates as \\udxxx, as a hostile client sends them.
    return service.client.post(path, content=json.dumps(body),
                               headers={"Content-Type": "application/json"})


# --- one text rule for every string ------------------------------------------------------------
@pytest.mark.parametrize("bad, word", [("\udc00", "surrogate"), ("wooden\x00floor", "NUL"),
                                       ("a \ud800 floor", "surrogate")])
def test_experiment_prompts_get_the_text_rule(any_service, scene, bad, word):
    before = _rows(any_service)
    bodies = [
        {"name": "ablation", "runs": [{"scene_id": scene, "prompts": {"floor": bad}}]},
        {"name": "ablation", "runs": [{"scene_id": scene, "prompts": {bad: "wooden floor"}}]},
        {"name": bad, "runs": [{"scene_id": scene, "prompts": {"floor": "wooden floor"}}]},
        {"name": "ablation", "runs": [{"scene_id": scene, "prompts": {"floor": "wooden floor"}}],
         "variants": {"base": {}, bad: {"mask": "none"}}},
        {"name": "ablation", "runs": [{"scene_id": scene, "prompts": {"floor": "wooden floor"}}],
         "options": {"text_template": bad + " {}"}},
    ]
    for body in bodies:
        detail = _one_sentence(_post_json(any_service, "/experiments", body), 422)
        assert word in detail, detail
    assert _rows(any_service) == before
    _still_answers(any_service)


def test_experiment_prompts_have_the_jobs_length_and_style_rules(any_service, scene):
    before = _rows(any_service)
    for prompts, word in (({"floor": "x" * 1001}, "longer than 1000"),
                          ({"k" * 100: "wooden floor"}, "longer than 64"),
                          ({"floor": "image:/etc/passwd"}, "style-image")):
        body = {"name": "e", "runs": [{"scene_id": scene, "prompts": prompts}]}
        assert word in _one_sentence(_post_json(any_service, "/experiments", body), 422)
    assert _rows(any_service) == before


@pytest.mark.parametrize("method, path, kw", [
    ("GET", "/study/a%00b", {}),
    ("GET", "/study/{uuid}?pid=%00", {}),
    ("GET", "/study/{uuid}?pid=%ED%A0%80", {}),
    ("POST", "/study/{uuid}/choice", {"json": {"trial": "\x00", "side": "a"}}),
    ("POST", "/study/{uuid}/consent", {"data": {"pid": "p\x00"}}),
    ("GET", "/studies/a%00b", {}),
    ("POST", "/studies", {"json": {"name": "s\x00", "jobs": []}}),
    ("GET", "/app/jobs/a%00b", {}),
    ("GET", "/app/scenes/a%00b", {}),
    ("GET", "/app/studies/a%00b", {}),
    # with the sign-in page's cookie (without it the form is refused unread, 403)
    ("POST", "/app/login", {"data": {"token": "t\x00", "next": "/app"},
                            "headers": {"Cookie": "lasst_app_login=nonce"}}),
    ("GET", "/experiments/a%00b", {}),
    ("GET", "/jobs?status=%00", {}),
    ("GET", "/jobs?x%00=1", {}),
    ("GET", "/scenes?dataset=%FF", {}),
])
def test_nul_and_surrogates_are_refused_on_every_route(any_service, method, path, kw):
    before = _rows(any_service)
    path = path.replace("{uuid}", str(uuid.uuid4()))
    r = any_service.client.request(method, path, **kw)
    detail = _one_sentence(r, 422)
    assert any(w in detail for w in ("NUL", "surrogate", "UTF-8")), detail
    assert _rows(any_service) == before
    _still_answers(any_service)


def test_nul_in_a_multipart_field_and_latin1_headers(any_service, scannet_pair):
    mesh, labels = scannet_pair
    before = _rows(any_service)
    files = set(any_service.stored_files())
    r = any_service.client.post("/scenes", files={"mesh": (mesh.name, mesh.read_bytes())},
                                data={"dataset": "scannet\x00"})
    _one_sentence(r, 422)
    r = any_service.client.get("/jobs", headers={"Idempotency-Key": "caf\xe9".encode("latin-1")})
    assert r.status_code == 200  # a GET ignores the header; latin-1 is allowed by HTTP
    assert _rows(any_service) == before
    assert set(any_service.stored_files()) == files


# --- body cap, and the token before the body ----------------------------------------------------
def test_the_token_is_checked_before_the_body(pg_service):
    bare = httpx.Client(base_url=pg_service.base_url, timeout=30)
    for body in (b'{"scene_id": "x", "prompts": ', b"\xff\xfe not json", b"[" * 100000):
        for path in ("/jobs", "/experiments", "/studies"):
            r = bare.post(path, content=body, headers={"Content-Type": "application/json"})
            assert r.status_code == 401, (path, r.status_code, r.text[:200])
    bare.close()


def test_json_bodies_are_capped_while_read(pg_service):
    jobs = pg_service.count_rows("jobs")
    big = json.dumps({"scene_id": "x", "prompts": {"floor": "y" * (5 * 1024 * 1024)}})
    r = pg_service.client.post("/jobs", content=big, headers={"Content-Type": "application/json"})
    assert "LASST_MAX_BODY_MB" in _one_sentence(r, 413)

    def chunks():  # no Content-Length: counted while streaming
        yield b'{"scene_id": "x", "prompts": {"floor": "'
        for _ in range(80):
            yield b"y" * 65536
        yield b'"}}'

    r = pg_service.client.post("/jobs", content=chunks(),
                               headers={"Content-Type": "application/json"})
    assert "LASST_MAX_BODY_MB" in _one_sentence(r, 413)
    assert pg_service.count_rows("jobs") == jobs
    _still_answers(pg_service)


def _rss_kb(pid: int, field: str = "VmRSS") -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} for process {pid}")


def _send_huge(url: str, path: str, total: int, headers: str = "") -> int:
    """POST ``total`` bytes of JSON-ish junk with a Content-Length, stopping when the server
    answers; the status the server gave."""
    parts = urlsplit(url)
    sock = socket.create_connection((parts.hostname, parts.port), timeout=30)
    head = (f"POST {path} HTTP/1.1\r\nHost: {parts.hostname}\r\nContent-Type: application/json"
            f"\r\nContent-Length: {total}\r\n{headers}\r\n").encode()
    sock.sendall(head + b'{"scene_id": "')
    chunk = b"x" * (1 << 20)
    sent = 0
    answer = b""
    try:
        while sent < total:
            readable, _, _ = select.select([sock], [], [], 0)
            if readable:
                break
            sock.sendall(chunk)
            sent += len(chunk)
    except (BrokenPipeError, ConnectionResetError):
        pass
    try:
        while b"\r\n" not in answer:
            data = sock.recv(65536)
            if not data:
                break
            answer += data
    except (ConnectionResetError, socket.timeout):
        pass
    sock.close()
    return int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/") else -1


@pytest.fixture()
def own_api(pg_service, tmp_path):
    """A second API process on the same database, whose memory the test reads."""
    env = dict(pg_service.env)
    proc, url = start_api(env, tmp_path / "api.log")
    try:
        yield proc, url
    finally:
        stop_proc(proc)


def test_a_200_mb_body_without_a_token_costs_no_memory(own_api):
    proc, url = own_api
    httpx.get(url + "/jobs", timeout=10)  # warm the route
    before = _rss_kb(proc.pid)
    peak = [before]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _rss_kb(proc.pid))
            time.sleep(0.01)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        codes = []
        threads = [threading.Thread(target=lambda: codes.append(
            _send_huge(url, "/jobs", 200 * 1024 * 1024))) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
    finally:
        stop.set()
        sampler.join()
    assert codes == [401, 401, 401], codes
    growth_mb = (peak[0] - before) / 1024
    print(f"three 200 MB bodies without a token: API growth {growth_mb:.1f} MB")
    assert growth_mb < 50, f"the API grew by {growth_mb:.0f} MB"
    assert httpx.get(url + "/healthz", timeout=10).status_code == 200


# --- storage keys are ids, never globs ----------------------------------------------------------
def _raw(service, method: str, path: str) -> tuple[int, str]:
    """A request whose path is sent as written (httpx would resolve '..')."""
    parts = urlsplit(service.base_url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
    try:
        conn.request(method, path, headers={"Authorization": f"Bearer {service.token}"})
        r = conn.getresponse()
        return r.status, r.read().decode("utf-8", "replace")
    finally:
        conn.close()


def _tree(root) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def test_deletes_take_ids_not_globs(any_service, scene):
    results = any_service.data_dir / "results"
    others = [str(uuid.uuid4()) for _ in range(2)]
    for job_id in others:  # what running jobs of others have on disk
        (results / f".{job_id}.tmp-123-abc").mkdir(parents=True)
        (results / f".{job_id}.tmp-123-abc" / "scene.obj").write_text("v 0 0 0\n")
        (results / job_id).mkdir()
    tree = _tree(any_service.data_dir)
    rows = _rows(any_service)
    for method, path in (("DELETE", "/jobs/%2A"), ("DELETE", "/jobs/*"), ("DELETE", "/jobs/.."),
                         ("DELETE", "/jobs/%2E%2E"), ("DELETE", "/scenes/.."),
                         ("DELETE", "/scenes/%2E%2E"), ("DELETE", "/scenes/%2A"),
                         ("DELETE", "/jobs/.%2A"), ("POST", "/jobs/%2A/cancel"),
                         ("GET", "/jobs/..%2Fscenes/result.obj")):
        code, text = _raw(any_service, method, path)
        assert code in (404, 405, 422), (method, path, code, text[:200])
        assert code == 405 or "detail" in json.loads(text), text[:200]
    assert _tree(any_service.data_dir) == tree
    assert _rows(any_service) == rows
    _still_answers(any_service)
    for job_id in others:
        any_service.client.delete(f"/jobs/{job_id}")
    assert not any(p.name.startswith(f".{others[0]}") for p in results.iterdir())


def test_storage_refuses_keys_that_are_not_ids(tmp_path):
    from server.core.storage import LocalStorage

    storage = LocalStorage(tmp_path)
    storage.ensure_dirs()
    keep = tmp_path / "results" / ".abc.tmp-1"
    keep.mkdir()
    for bad in ("*", "..", ".", "a/b", "", "?", "[a]", "a*"):
        with pytest.raises(ValueError, match="id"):
            storage.delete_job_files(bad)
        with pytest.raises(ValueError, match="id"):
            storage.remove_partial_results(bad)
    assert keep.is_dir()


# --- numbers out of every range ----------------------------------------------------------------
@pytest.mark.parametrize("path", ["/jobs?offset=9223372036854775808", "/scenes?offset=1e400",
                                  "/experiments?offset=9223372036854775808",
                                  "/jobs?limit=99999999999999999999"])
def test_huge_paging_numbers(any_service, path):
    _one_sentence(any_service.client.get(path), 422)
    _still_answers(any_service)


def test_huge_label_values_and_face_indices(any_service, room):
    before = _rows(any_service)
    files = set(any_service.stored_files())
    n = len(room.vertices)
    lines = [f"v {x} {y} {z}" for x, y, z in room.vertices]
    faces = [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in room.faces]
    mesh = ("\n".join(lines + faces) + "\n").encode()
    labels = "\n".join(["99999999999999999999999"] + ["1"] * (n - 1)).encode()
    r = any_service.client.post("/scenes", files={"mesh": ("room.obj", mesh),
                                                  "labels": ("labels.txt", labels)})
    assert "label" in _one_sentence(r, 422)
    bad_face = ("\n".join(lines + faces[:-1] + ["f 1 2 99999999999999999999"]) + "\n").encode()
    r = any_service.client.post("/scenes", files={"mesh": ("room.obj", bad_face)})
    assert "face" in _one_sentence(r, 422)
    assert _rows(any_service) == before
    assert set(any_service.stored_files()) == files
    _still_answers(any_service)


# --- strict types --------------------------------------------------------------------------------
@pytest.mark.parametrize("change", [
    {"iterations": "5"}, {"iterations": True}, {"seed": "1"}, {"seed": False},
    {"options": {"n_views": True}}, {"options": {"lr": "0.01"}}, {"options": {"n_augs": "2"}},
    {"options": {"image_size": 64.5}}, {"options": {"cull_back_faces": 1}},
    {"options": {"hsv_weights": [1, "2", 3]}},
])
def test_settings_take_their_own_types_only(any_service, scene, change):
    before = _rows(any_service)
    body = {"scene_id": scene, "prompts": {"floor": "wooden floor"}, "iterations": 2, **change}
    _one_sentence(_post_json(any_service, "/jobs", body), 422)
    exp = {"name": "e", "runs": [{"scene_id": scene, "prompts": {"floor": "wooden floor"}}],
           **{k: v for k, v in change.items() if k in ("iterations", "options")}}
    if "seed" in change:
        exp["seeds"] = [change["seed"]]
    _one_sentence(_post_json(any_service, "/experiments", exp), 422)
    assert _rows(any_service) == before


# --- /healthz tells the public only whether the service is up ------------------------------------
def test_public_healthz_names_no_worker_and_no_model(pg_service):
    from server.core.models import WorkerProcess

    engine = sa.create_engine(pg_service.db_url)
    name = f"secret-host-{uuid.uuid4().hex[:6]}:1"
    now = dt.datetime.now(dt.timezone.utc)
    with engine.begin() as conn:
        conn.execute(sa.insert(WorkerProcess.__table__).values(
            name=name, clip_model="/srv/secret-models/clip", model_status="loaded",
            model_error=None, heartbeat_at=now + dt.timedelta(seconds=60), started_at=now))
    try:
        bare = httpx.get(pg_service.base_url + "/healthz", timeout=10)
        assert bare.status_code == 200, bare.text
        assert "secret" not in bare.text and "clip" not in bare.text.lower(), bare.text
        assert bare.json()["database"]["ok"] is True
        full = pg_service.client.get("/healthz")
        assert name in full.text and "/srv/secret-models/clip" in full.text
    finally:
        with engine.begin() as conn:
            conn.execute(sa.delete(WorkerProcess.__table__).where(
                WorkerProcess.__table__.c.name == name))
        engine.dispose()



# --- uploads that decode to far more than they weigh --------------------------------------------
def _budget_files():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "lasst" / "test_scene_budgets.py"
    spec = importlib.util.spec_from_file_location("scene_budget_files", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_uploads_over_the_decoded_budgets(any_service, tmp_path):
    files_module = _budget_files()
    before = _rows(any_service)
    files = set(any_service.stored_files())
    texture = files_module.textured_glb(tmp_path / "texture.glb", 6000)
    instances = files_module.instanced_glb(tmp_path / "instances.glb", 5000)
    indices = files_module.index_bomb_glb(tmp_path / "indices.glb")
    wide = files_module.wide_line_obj(tmp_path / "wide.obj")
    draco = files_module.draco_glb(tmp_path / "draco.glb")
    for path, words in ((texture, ["texels", "LASST_MAX_TEXTURE_MPX"]),
                        (instances, ["vertices", "LASST_MAX_SCENE_VERTICES"]),
                        (indices, ["10,000,000 faces", "LASST_MAX_SCENE_FACES"]),
                        (wide, ["2,500 numbers"]),
                        (draco, ["KHR_draco_mesh_compression", "cannot decode"])):
        r = any_service.client.post("/scenes", files={"mesh": (path.name, path.read_bytes())})
        detail = _one_sentence(r, 413, 422)
        for w in words:
            assert w in detail, detail
    for lib in ("/etc/passwd", "/etc/nope"):
        obj = f"mtllib {lib}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
        r = any_service.client.post("/scenes", files={"mesh": ("scan.obj", obj.encode())})
        assert "beside" in _one_sentence(r, 422)
    assert _rows(any_service) == before
    assert set(any_service.stored_files()) == files
    _still_answers(any_service)


# --- an integer longer than Python reads --------------------------------------------------------
@pytest.mark.parametrize("path", ["/jobs", "/experiments", "/studies"])
def test_an_integer_of_5000_digits_is_the_documented_422(any_service, path):
    before = _rows(any_service)
    body = '{"scene_id": "x", "iterations": ' + "9" * 5000 + ', "prompts": {"floor": "wood"}}'
    r = any_service.client.post(path, content=body, headers={"Content-Type": "application/json"})
    assert "4300 digits" in _one_sentence(r, 422)
    assert _rows(any_service) == before
    _still_answers(any_service)
