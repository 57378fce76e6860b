"""The object-store backend (``LASST_STORAGE_URL=s3://bucket/prefix``) against a real S3-compatible
server, moto's, started here as a subprocess on 127.0.0.1: the API (uvicorn) and a Celery worker
each with their own data directory, sharing no directory, only PostgreSQL, Redis and the store."""
from __future__ import annotations

import gzip
import hashlib
import io
import json
import re
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from lasst_server_testlib import (TOKEN, Worker, base_env, free_port, pg_url_for_schema, start_api,
                                  stop_proc, u8, wait_http)

import boto3  # the test extra brings it with moto

BUCKET = "lasst-test"
PREFIX = "deploy-a"


@pytest.fixture(scope="module")
def s3_server(tmp_path_factory):
    """``python -m moto.server`` on a free port of 127.0.0.1, with one bucket."""
    port = free_port()
    log = open(tmp_path_factory.mktemp("moto") / "moto.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                            stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_http(url, timeout=60, proc=proc)
        aws = {"AWS_ENDPOINT_URL": url, "AWS_ACCESS_KEY_ID": "test-key",
               "AWS_SECRET_ACCESS_KEY": "test-secret", "AWS_DEFAULT_REGION": "us-east-1"}
        client = boto3.client("s3", endpoint_url=url, aws_access_key_id="test-key",
                              aws_secret_access_key="test-secret", region_name="us-east-1")
        client.create_bucket(Bucket=BUCKET)
        yield aws, client
    finally:
        stop_proc(proc)
        log.close()


def _objects(client, prefix: str = PREFIX + "/") -> dict[str, int]:
    out: dict[str, int] = {}
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=BUCKET, Prefix=prefix):
        out.update({o["Key"]: o["Size"] for o in page.get("Contents", ())})
    return out


def _files(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())


@pytest.fixture()
def s3_storage(s3_server, tmp_path, monkeypatch):
    """An ``S3Storage`` in this process, on its own prefix."""
    from server.core.storage_s3 import S3Storage

    aws, _ = s3_server
    for k, v in aws.items():
        monkeypatch.setenv(k, v)
    return S3Storage(tmp_path / "local", f"s3://{BUCKET}/unit-{time.monotonic_ns()}")


def test_verbs_stream_both_ways_in_bounded_memory(s3_storage, s3_server):
    """Writes and reads 96 MiB through the store without holding it in memory; the verbs keep
    the local backend's meaning (missing files, delete of a prefix, put_dir's last file)."""
    from server.core.storage import LocalStorage

    _, client = s3_server
    size, block = 96 * 1024 * 1024, 1024 * 1024

    class Pattern(io.RawIOBase):  # a non-seekable stream, as an upload body is
        def __init__(self) -> None:
            self.sent = 0
            self.digest = hashlib.sha256()

        def readable(self) -> bool:
            return True

        def readinto(self, b) -> int:
            n = min(len(b), size - self.sent, block - self.sent % block)
            data = bytes([self.sent // block % 251]) * n
            b[:n] = data
            self.digest.update(data)
            self.sent += n
            return n

    tracemalloc.start()
    try:
        source = Pattern()
        s3_storage.write("big/blob.bin", source)
        _, upload_peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        seen, digest = 0, hashlib.sha256()
        with s3_storage.open("big/blob.bin") as fh:
            while chunk := fh.read(block):
                digest.update(chunk)
                seen += len(chunk)
        _, download_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert seen == size == s3_storage.size("big/blob.bin")
    assert digest.hexdigest() == source.digest.hexdigest()
    print(f"peak memory: upload {upload_peak / 2**20:.1f} MiB, download {download_peak / 2**20:.1f} MiB")
    assert upload_peak < size / 2, f"upload held {upload_peak / 2**20:.0f} MiB"
    assert download_peak < 8 * 1024 * 1024, f"download held {download_peak / 2**20:.0f} MiB"

    with pytest.raises(FileNotFoundError):
        s3_storage.open("big/missing")
    with pytest.raises(FileNotFoundError):
        with s3_storage.local_copy("big/missing"):
            pass
    with pytest.raises(ValueError):
        s3_storage.exists("../outside")

    for storage in (s3_storage, LocalStorage(s3_storage.data_dir.parent / "plain")):
        src = storage.data_dir / "src"
        (src / "sub").mkdir(parents=True)
        for name in ("a.txt", "report.json", "sub/b.txt"):
            (src / name).write_text(name)
        storage.put_dir("results/x", src, last="report.json")
        assert not src.exists()
        assert storage.exists("results/x/sub/b.txt") and storage.exists("results/x/report.json")
        with storage.local_copy("results/x/a.txt") as p:
            assert p.name == "a.txt" and p.read_text() == "a.txt"
        storage.write("results/xy/keep.txt", b"keep")  # a sibling with a common name prefix
        storage.delete("results/x")
        assert not storage.exists("results/x/a.txt") and not storage.exists("results/x/report.json")
        assert storage.exists("results/xy/keep.txt")
        with storage.output_dir("results/y", last="report.json") as out:
            out.mkdir()
            (out / "report.json").write_text("{}")
        assert storage.exists("results/y/report.json")
        with pytest.raises(RuntimeError):
            with storage.output_dir("results/z") as out:
                out.mkdir()
                (out / "f").write_text("x")
                raise RuntimeError("the run failed")
        # The local backend's output_dir is the final place (the writer's rename makes it
        # atomic); the object store's is sent only after the block succeeded.
        assert storage.exists("results/z/f") == (storage.kind == "file")
        storage.health_check()
    # Nothing of the object store's transfers stays on the local disk.
    assert _files(s3_storage.data_dir) == []


def test_put_dir_sends_the_last_file_last(s3_storage, monkeypatch):
    order: list[str] = []
    real = s3_storage.write
    monkeypatch.setattr(s3_storage, "write", lambda key, src: (order.append(key), real(key, src)))
    src = s3_storage.data_dir / "run"
    src.mkdir(parents=True)
    for name in ("report.json", "scene.obj", "after.png", "before.png"):
        (src / name).write_bytes(b"x")
    s3_storage.put_dir("results/j", src, last="report.json")
    assert order[-1] == "results/j/report.json" and len(order) == 4


def test_two_hosts_share_only_the_store(s3_server, pg_schema, redis_url, tiny_clip, scannet_pair,
                                        room, tmp_path):
    """Upload (a scan's labels and labels=auto), jobs run by a worker that shares no directory
    with the server, result download (API and web app), and a study's viewer assets, every file
    through the object store."""
    from lasst.scene import read_obj

    from server.core.storage import RESULT_FILES

    from lasst.scene.export import parse_glb

    aws, client = s3_server
    db_url = pg_url_for_schema(pg_schema)
    from alembic import command

    from server.core.migrate import alembic_config

    command.upgrade(alembic_config(db_url), "head")
    shared = dict(aws, LASST_STORAGE_URL=f"s3://{BUCKET}/{PREFIX}", LASST_DATABASE_URL=db_url,
                  LASST_BROKER_URL=redis_url, LASST_API_TOKEN=TOKEN)
    server_dir, worker_dir = tmp_path / "host-a", tmp_path / "host-b"
    api, url = start_api(base_env(server_dir, tiny_clip, **shared), tmp_path / "api.log")
    worker = None
    try:
        import httpx

        http = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60)
        assert http.get("/healthz").json()["storage"]["ok"] is True
        mesh, labels = scannet_pair
        r = http.post("/scenes", data={"dataset": "scannet"}, files={
            "mesh": (mesh.name, mesh.read_bytes()), "labels": (labels.name, labels.read_bytes())})
        assert r.status_code == 201, r.text
        scene = r.json()
        stored = _objects(client)
        assert stored == {f"{PREFIX}/scenes/{scene['id']}/mesh.ply": mesh.stat().st_size,
                          f"{PREFIX}/scenes/{scene['id']}/mesh.labels.ply": labels.stat().st_size}
        bad = http.post("/scenes", files={"mesh": ("broken.ply", b"ply\nformat nonsense\n")})
        assert bad.status_code == 422 and _objects(client) == stored
        assert _files(server_dir) == []

        # labels=auto: the predicted label file, its sidecar and its per-vertex confidence are
        # stored side by side.
        r = http.post("/scenes", data={"dataset": "other", "labels": "auto"},
                      files={"mesh": (mesh.name, mesh.read_bytes())})
        assert r.status_code == 201, r.text
        auto_scene = r.json()
        auto_files = {k.rsplit("/", 1)[1]
                      for k in _objects(client, f"{PREFIX}/scenes/{auto_scene['id']}/")}
        assert auto_files == {"mesh.ply", "mesh.txt", "mesh.txt.json", "mesh.txt.confidence.txt"}
        assert auto_scene["labels_provenance"]["predicted"] is True
        assert _files(server_dir) == []

        worker = Worker(base_env(worker_dir, tiny_clip, **shared), tmp_path / "worker.log").start()
        body = {"scene_id": scene["id"], "prompts": {"floor": "wooden floor"}, "iterations": 4,
                "seed": 1, "options": {"image_size": 64, "max_views": 6, "min_views": 3,
                                       "search_candidates": 30, "score_views": 3}}
        jobs = []
        for regularization in ("hsv", "none"):
            r = http.post("/jobs", json=dict(body, regularization=regularization))
            assert r.status_code == 202, r.text
            jobs.append(r.json()["id"])
        # On the predicted labels (regularization rgb: outside the study's comparison below).
        r = http.post("/jobs", json=dict(body, scene_id=auto_scene["id"], regularization="rgb"))
        assert r.status_code == 202, r.text
        auto_job = r.json()["id"]
        for job_id in [*jobs, auto_job]:
            deadline = time.monotonic() + 180
            while (job := http.get(f"/jobs/{job_id}").json())["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, job
                time.sleep(0.2)
            assert job["status"] == "succeeded", (job, (tmp_path / "worker.log").read_text()[-3000:])
            results = {k.rsplit("/", 1)[1] for k in _objects(client, f"{PREFIX}/results/{job_id}/")}
            assert results == set(RESULT_FILES.values())
        # The worker read the sidecar from the store: the report says how the labels were made.
        assert (http.get(f"/jobs/{auto_job}/report.json").json()["labels_predicted"]
                == auto_scene["labels_provenance"])

        r = http.get(f"/jobs/{jobs[0]}/result.obj")
        assert r.status_code == 200
        key = f"{PREFIX}/results/{jobs[0]}/scene.obj"
        assert r.content == client.get_object(Bucket=BUCKET, Key=key)["Body"].read()
        assert int(r.headers["content-length"]) == len(r.content)
        (tmp_path / "result.obj").write_bytes(r.content)
        _, faces, colors = read_obj(tmp_path / "result.obj")
        np.testing.assert_array_equal(faces, room.faces)
        keep = room.labels != 2
        np.testing.assert_array_equal(u8(colors[keep]), u8(room.colors[keep]))
        assert not np.array_equal(u8(colors[~keep]), u8(room.colors[~keep]))
        assert http.get(f"/jobs/{jobs[0]}/report.json").json()["categories"][0]["name"] == "floor"
        assert http.get(f"/jobs/{jobs[1]}/after.png").content.startswith(b"\x89PNG")

        glb_key = f"{PREFIX}/results/{jobs[0]}/{RESULT_FILES['result.glb']}"
        glb = client.get_object(Bucket=BUCKET, Key=glb_key)["Body"].read()
        assert http.get(f"/jobs/{jobs[0]}/result.glb").content == glb
        # The viewer's scene mesh: built from the store on first request, cached in it.
        viewer = http.get(f"/scenes/{scene['id']}/mesh.glb", headers={"Accept-Encoding": "gzip"})
        assert viewer.status_code == 200 and viewer.headers["content-encoding"] == "gzip"
        assert parse_glb(viewer.content)[0]["accessors"][0]["count"] == len(room.vertices)
        assert f"{PREFIX}/scenes/{scene['id']}/viewer.glb.gz" in _objects(client)

        # The web app's session reads the same files from the store, through the API's route.
        app = httpx.Client(base_url=url, timeout=60)
        login = app.get("/app/login")
        csrf = re.search(r'name="csrf_token" value="([^"]+)"', login.text).group(1)
        r = app.post("/app/login", data={"token": TOKEN, "csrf_token": csrf, "next": "/app/jobs"})
        assert r.status_code == 303, r.text
        assert f'href="/jobs/{jobs[0]}/result.glb"' in app.get(f"/app/jobs/{jobs[0]}").text
        r = app.get(f"/jobs/{jobs[0]}/result.glb")
        assert r.status_code == 200 and r.content == glb
        assert r.headers["content-type"] == "model/gltf-binary"
        assert f'{jobs[0]}-result.glb' in r.headers["content-disposition"]
        page = app.get(f"/app/jobs/{jobs[0]}")
        assert page.status_code == 200 and "wooden floor" in page.text  # its report's rows
        for data_url in (f"/jobs/{jobs[0]}/result.glb", f"/scenes/{scene['id']}/mesh.glb"):
            r = app.get(data_url)
            assert r.status_code == 200 and len(r.content) > len(room.vertices), data_url

        # A result that vanished from the store is a 410, not a server error.
        client.delete_object(Bucket=BUCKET, Key=f"{PREFIX}/results/{jobs[1]}/before.png")
        assert http.get(f"/jobs/{jobs[1]}/before.png").status_code == 410
        assert app.get(f"/jobs/{jobs[1]}/before.png").status_code == 410  # by the session too

        # The study toolbox: its viewer meshes are built from the stored files and cached there.
        r = http.post("/studies", json={"name": "s3", "group_size": 1, "comparisons": [
            {"name": "reg", "setting_a": {"regularization": "hsv"},
             "setting_b": {"regularization": "none"}}]})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        participant = httpx.Client(base_url=url, timeout=60)
        assert participant.get(f"/study/{sid}").status_code == 200
        participant.post(f"/study/{sid}/consent", data={"pid": ""})
        page = participant.get(f"/study/{sid}/trial")
        assert page.status_code == 200, page.text
        cfg = json.loads(re.search(r'id="trial-config">(.*?)</script>', page.text, re.S).group(1))
        raw = participant.get(cfg["room"], headers={"Accept-Encoding": "identity"})
        assert raw.status_code == 200, raw.text
        doc, _ = parse_glb(raw.content)
        assert doc["accessors"][0]["count"] == len(room.vertices)
        zipped = participant.get(cfg["room"], headers={"Accept-Encoding": "gzip"})
        assert zipped.status_code == 200 and zipped.content == raw.content
        for side in ("left", "right"):
            colours = participant.get(cfg["colors"][side])
            assert colours.status_code == 200 and len(colours.content) == 3 * len(room.vertices)
        # The room (a gzipped GLB) and the two sides' colours (and, for the practice, none yet).
        cached = [k for k in _objects(client) if "/study_cache/" in k]
        assert len(cached) == 3
        glb = next(k for k in cached if k.endswith(".glb.gz"))
        parse_glb(gzip.decompress(client.get_object(Bucket=BUCKET, Key=glb)["Body"].read()))

        # Neither host kept a scene, a result or a cache file of its own.
        assert _files(server_dir) == []
        assert _files(worker_dir) == []
    finally:
        if worker is not None:
            worker.stop()
        stop_proc(api)
