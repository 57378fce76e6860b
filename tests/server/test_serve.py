"""The embedded default, `lasst serve`, started as a subprocess: SQLite + the data directory + a
worker child process; the token is printed and saved; queued jobs survive a restart."""
from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from lasst_server_testlib import FAST_OPTIONS as FAST
from lasst_server_testlib import REPO, cli_env, wait_healthy


def _serve_command() -> list[str]:
    """`lasst serve`, found through the `lasst.commands` entry point (see `serve_env`)."""
    return [sys.executable, "-m", "lasst", "serve"]


class Serve:
    def __init__(self, data_dir: Path, env: dict[str, str], *extra: str) -> None:
        with __import__("socket").socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.proc = subprocess.Popen(
            _serve_command() + ["--port", str(self.port), "--data-dir", str(data_dir), *extra],
            env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()
        self.url = self.token = None
        deadline = time.monotonic() + 60
        while self.token is None:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError("lasst serve did not start:\n" + "".join(self.output))
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            m = re.search(r"(http://\S+)\s+\(API docs", line)
            if m:
                self.url = m.group(1)
            m = re.search(r"API token: (\S+)", line)
            if m:
                self.token = m.group(1)
        self.client = httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {self.token}"},
                                   timeout=30)
        wait_healthy(self.client, self.proc, time.monotonic() + 30, lambda: "".join(self.output))

    def _pump(self) -> None:
        for raw in self.proc.stdout:
            line = raw.decode("utf-8", "replace")
            self.output.append(line)
            self.lines.put(line)

    def stop(self) -> int:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def wait(self, job_id: str, statuses=("succeeded",), timeout: float = 90) -> dict:
        deadline = time.monotonic() + timeout
        job = None
        while time.monotonic() < deadline:
            job = self.client.get(f"/jobs/{job_id}").json()
            if job["status"] in statuses or job["status"] in ("succeeded", "failed", "cancelled"):
                break
            time.sleep(0.15)
        assert job and job["status"] in statuses, (job, "".join(self.output[-40:]))
        return job


@pytest.fixture()
def serve_env(tiny_clip, service_metadata):
    return cli_env(tiny_clip, service_metadata)


def _upload(serve: Serve, mesh: Path, labels: Path) -> dict:
    r = serve.client.post("/scenes", data={"dataset": "scannet"}, files={
        "mesh": (mesh.name, mesh.read_bytes()), "labels": (labels.name, labels.read_bytes())})
    assert r.status_code == 201, r.text
    return r.json()


def _job(serve: Serve, scene_id: str, iterations: int) -> dict:
    r = serve.client.post("/jobs", json={"scene_id": scene_id, "prompts": {"floor": "wooden floor"},
                                         "iterations": iterations, "options": FAST})
    assert r.status_code == 202, r.text
    return r.json()


def _wait_running(s: Serve, job_id: str) -> None:
    deadline = time.monotonic() + 60
    while True:
        j = s.client.get(f"/jobs/{job_id}").json()
        if j["status"] == "running" and (j["progress"]["iteration"] or 0) > 0:
            return
        assert j["status"] in ("queued", "running") and time.monotonic() < deadline, j
        time.sleep(0.1)


def test_serve_end_to_end_kill_and_restart(serve_env, tmp_path, scannet_pair, room):
    """One embedded service: a job end to end; SIGKILL of its worker mid-job (the supervisor
    restarts it, the job completes once); a job queued while stopped runs after a restart."""
    import sqlite3

    from lasst.scene import read_obj

    data = tmp_path / "data"
    mesh, labels = scannet_pair
    s = Serve(data, serve_env)
    try:
        assert s.token == (data / "api_token").read_text().strip()
        assert (data / "lasst.sqlite3").is_file()
        assert httpx.get(s.url + "/docs").status_code == 200
        assert httpx.get(s.url + "/scenes").status_code == 401
        second = subprocess.run(_serve_command() + ["--port", "1", "--data-dir", str(data)],
                                env=serve_env, cwd=REPO, capture_output=True, text=True, timeout=60)
        assert second.returncode != 0 and "already using" in second.stderr, second
        scene = _upload(s, mesh, labels)
        job = _job(s, scene["id"], 5)
        done = s.wait(job["id"])
        assert done["progress"]["iteration"] == 5
        obj = tmp_path / "out.obj"
        obj.write_bytes(s.client.get(f"/jobs/{job['id']}/result.obj").content)
        _, faces, colors = read_obj(obj)
        assert len(colors) == len(room.vertices)
        np.testing.assert_array_equal(faces, room.faces)
        keep = room.labels != 2
        np.testing.assert_array_equal(np.round(colors[keep] * 255), np.round(room.colors[keep] * 255))

        long_job = _job(s, scene["id"], 30)
        _wait_running(s, long_job["id"])
        con = sqlite3.connect(data / "lasst.sqlite3")
        worker = con.execute("SELECT worker FROM jobs WHERE id = ?", (long_job["id"],)).fetchone()[0]
        con.close()
        os.kill(int(worker.rpartition(":")[2]), signal.SIGKILL)
        done = s.wait(long_job["id"], timeout=90)
        assert done["attempts"] == 2
        assert [p.name for p in (data / "results").iterdir() if long_job["id"] in p.name] == [long_job["id"]]
    finally:
        assert s.stop() is not None

    # Queued while the service stops (no worker this time), run when it starts again.
    s = Serve(data, serve_env, "--no-worker")
    try:
        pending = _job(s, scene["id"], 3)
        time.sleep(0.5)
        assert s.client.get(f"/jobs/{pending['id']}").json()["status"] == "queued"
    finally:
        s.stop()
    s = Serve(data, dict(serve_env, LASST_API_TOKEN="from-env"))
    try:
        assert s.token == "from-env"  # LASST_API_TOKEN wins over the saved one
        s.wait(pending["id"])
        assert s.client.get("/jobs", params={"status": "succeeded"}).json()["total"] == 3
    finally:
        s.stop()
