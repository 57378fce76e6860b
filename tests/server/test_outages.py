"""Outages are answered in JSON, never as a text page or a dropped connection: a database that
goes away (the connection to the real PostgreSQL cut by a proxy the test controls) answers 503
with Retry-After and the service recovers by itself; a full disk (a real tmpfs of a few MB as
the data directory) answers an upload 507, the scene's mesh.glb is still sent when its cache
cannot be written, and nothing is left half-written; on PostgreSQL and on SQLite."""
from __future__ import annotations

import os
import socket
import subprocess
import threading
import time
import uuid
from pathlib import Path

import httpx
import pytest

from lasst_server_testlib import TOKEN, base_env, free_port, migrated_api, start_api, stop_proc


class CuttableProxy:
    """A TCP proxy to ``target`` on a port of its own; ``cut()`` closes every connection and
    refuses new ones (the database is gone), ``restore()`` accepts again."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target, self.port = target, free_port()
        self._socks: list[socket.socket] = []
        self._lock = threading.Lock()
        self._listener: socket.socket | None = None

    def restore(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def cut(self) -> None:
        with self._lock:
            if self._listener is not None:
                try:  # wakes the thread blocked in accept()
                    self._listener.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                self._listener.close()
                self._listener = None
            for s in self._socks:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()
            self._socks.clear()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._socks += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass


def _json_error(r: httpx.Response, *codes: int) -> str:
    assert r.status_code in codes, (r.request.method, r.request.url.path, r.status_code,
                                    r.headers.get("content-type"), r.text[:300])
    assert r.headers["content-type"].startswith("application/json"), r.headers
    detail = r.json()["detail"]
    assert isinstance(detail, str) and 0 < len(detail) < 300, detail
    return detail


def test_a_database_outage_is_a_503_with_retry_after_and_heals(pg_service, tmp_path):
    proxy = CuttableProxy(("127.0.0.1", 5432))
    proxy.restore()
    db_url = pg_service.db_url.replace("127.0.0.1:5432", f"127.0.0.1:{proxy.port}")
    env = dict(pg_service.env, LASST_DATABASE_URL=db_url, LASST_RECOVER_ON_STARTUP="false")
    proc, url = start_api(env, tmp_path / "api.log")
    client = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60)
    try:
        assert client.get("/scenes").status_code == 200
        proxy.cut()
        requests = [("GET", "/scenes"), ("GET", "/jobs"), ("GET", "/experiments"),
                    ("GET", "/studies"), ("GET", f"/scenes/{uuid.uuid4()}"),
                    ("POST", "/jobs"), ("DELETE", f"/scenes/{uuid.uuid4()}")]
        for _ in range(2):  # the pool's dead connections first, then failed connects
            for method, path in requests:
                kw = {"json": {"scene_id": str(uuid.uuid4()), "prompts": {"floor": "wood"}}} \
                    if method == "POST" else {}
                r = client.request(method, path, **kw)
                detail = _json_error(r, 503)
                assert "database" in detail, (method, path, detail)
                assert int(r.headers["retry-after"]) > 0
        proxy.restore()
        deadline = time.monotonic() + 30
        while client.get("/scenes").status_code != 200:
            assert time.monotonic() < deadline, "the service did not recover"
            time.sleep(0.2)
        assert client.get("/jobs").status_code == 200
    finally:
        client.close()
        proxy.cut()
        stop_proc(proc)


@pytest.fixture()
def small_disk(tmp_path):
    """A real 24 MB tmpfs, unmounted afterwards."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.fail(f"this test mounts a small tmpfs as the data directory and needs root: "
                    f"{done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(disk: Path) -> list[Path]:
    """Files filling ``disk`` to its last block (big chunks, then small ones)."""
    fillers = []
    for i, chunk in enumerate((1 << 20, 4096, 64)):
        path = disk / f"filler-{i}.bin"
        try:
            with open(path, "wb") as fh:
                fillers.append(path)
                while True:
                    fh.write(b"\0" * chunk)
                    fh.flush()
        except OSError:
            pass
    return fillers


@pytest.fixture(params=["postgresql", "sqlite"])
def api_on_small_disk(request, small_disk, tiny_clip, tmp_path):
    data = small_disk / "data"
    logs = tmp_path / "logs"
    logs.mkdir()
    if request.param == "postgresql":
        pg = request.getfixturevalue("pg_service")
        db, broker = pg.db_url, pg.env["LASST_BROKER_URL"]
    else:
        db, broker = f"sqlite:///{data / 'lasst.sqlite3'}", f"sqla+sqlite:///{data / 'b.sqlite3'}"
    data.mkdir()
    with migrated_api(data, tiny_clip, db, broker, logs, LASST_MAX_UPLOAD_MB="8",
                      LASST_RECOVER_ON_STARTUP="false") as service:
        yield service, small_disk


def test_a_full_disk_answers_json_and_mesh_glb_is_still_sent(api_on_small_disk, scannet_pair):
    service, disk = api_on_small_disk
    mesh, labels = scannet_pair
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    scene = r.json()["id"]
    scenes_before = service.count_rows("scenes")
    fillers = _fill(disk)
    try:
        for encoding in ("gzip", "identity"):
            r = service.client.get(f"/scenes/{scene}/mesh.glb",
                                   headers={"Accept-Encoding": encoding})
            assert r.status_code == 200, r.text[:300]
            assert r.content[:4] == b"glTF"
        big = mesh.read_bytes() * 4  # larger than what is left: the staging write fails
        r = service.client.post("/scenes", files={"mesh": (mesh.name, big),
                                                  "labels": (labels.name, labels.read_bytes())})
        detail = _json_error(r, 507, 503)
        assert "disk" in detail, detail
        assert service.count_rows("scenes") == scenes_before
        assert not [p for p in (service.data_dir / "uploads").glob("staging-*/*")]
    finally:
        for path in fillers:
            path.unlink()
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    r = service.client.get(f"/scenes/{scene}/mesh.glb")
    assert r.status_code == 200 and r.content[:4] == b"glTF"
