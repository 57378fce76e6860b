"""`lasst submit`: a real ScanNet scan styled on `lasst serve` (embedded worker, tiny CLIP) from the
command line, against `lasst stylize` of the same scan and settings: the same files, a progress
bar, the scene reused on a second submit, the server's one-sentence refusal and a non-zero exit,
and Ctrl-C cancelling the job on the service."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lasst_server_testlib import FAST_OPTIONS, REPO, cli_env
from test_serve import Serve

SCAN = REPO.parent / "shared" / "scans" / "scene0470_00" / "scene0470_00_vh_clean_2.ply"
FAST_FLAGS = [f"--{k.replace('_', '-')}={v}" for k, v in FAST_OPTIONS.items()] + ["--iterations=3"]

pytestmark = pytest.mark.skipif(not SCAN.is_file(), reason=f"the real scan is not at {SCAN}")


def lasst(*args, env, timeout=600, **kw):
    return subprocess.run([sys.executable, "-m", "lasst", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, env=env, **kw)


@pytest.fixture(scope="module")
def env(tiny_clip, service_metadata):
    return cli_env(tiny_clip, service_metadata)


@pytest.fixture(scope="module")
def serve(env, tmp_path_factory):
    s = Serve(tmp_path_factory.mktemp("data"), env)
    try:
        yield s
    finally:
        s.stop()


def test_submit_writes_what_stylize_writes_and_shows_progress(serve, env, tmp_path):
    remote, local = tmp_path / "remote", tmp_path / "local"
    proc = lasst("submit", SCAN, "--prompt", "floor=wooden floor", "--server", serve.url,
                 "--token", serve.token, "-o", remote, "--dataset", "scannet", *FAST_FLAGS, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "uploaded the scene as" in proc.stderr, proc.stderr
    # tqdm's bar: the category, iterations done of all, and the loss.
    assert "3/3" in proc.stderr and "floor" in proc.stderr and "loss" in proc.stderr, proc.stderr
    # The service's worker writes the GLB and PLY exports too.
    ran = lasst("stylize", SCAN, "--prompt", "floor=wooden floor", "-o", local, "--quiet",
                "--formats", "glb,ply", *FAST_FLAGS, env=env)
    assert ran.returncode == 0, ran.stderr
    assert sorted(p.name for p in remote.iterdir()) == sorted(p.name for p in local.iterdir())
    for name in ("scene.obj", "report.json", "after.png"):
        assert (remote / name).stat().st_size > 100, name

    again = lasst("submit", SCAN, "--prompt", "floor=wooden floor", "--server", serve.url,
                  "--token", serve.token, "-o", tmp_path / "again", "--dataset", "scannet",
                  *FAST_FLAGS, env=env)
    assert again.returncode == 0, again.stderr
    assert "the service has this scene already" in again.stderr, again.stderr


def test_submit_says_the_servers_refusal_in_one_line(serve, env, tmp_path):
    bad_token = lasst("submit", SCAN, "--prompt", "floor=wooden floor", "--server", serve.url,
                      "--token", "not-the-token-0123", "-o", tmp_path / "out", *FAST_FLAGS, env=env)
    assert bad_token.returncode == 1
    last = bad_token.stderr.strip().splitlines()[-1]
    assert last.startswith("lasst: error: GET ") and "answered 401" in last, bad_token.stderr
    assert not (tmp_path / "out").exists()

    owned = lasst("submit", SCAN, "--prompt", "floor=wooden floor", "--server", serve.url,
                  "--token", serve.token, "-o", tmp_path / "out", "--threads=3", *FAST_FLAGS, env=env)
    assert owned.returncode == 1
    assert "answered 422" in owned.stderr and "threads" in owned.stderr, owned.stderr

    nowhere = lasst("submit", SCAN, "--prompt", "floor=wooden floor", "-o", tmp_path / "out",
                    env={k: v for k, v in env.items() if k != "LASST_SERVER"})
    assert nowhere.returncode == 2 and "LASST_SERVER" in nowhere.stderr, nowhere.stderr


def test_ctrl_c_cancels_the_job(serve, env, tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "lasst", "submit", SCAN, "--prompt", "floor=wooden floor",
         "--server", serve.url, "--token", serve.token, "-o", tmp_path / "out",
         *[f for f in FAST_FLAGS if not f.startswith("--iterations")], "--iterations=5000"],
        cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)
    job_id = None
    seen = []
    deadline = time.monotonic() + 300
    for line in proc.stderr:
        seen.append(line)
        if line.startswith("queued job "):
            job_id = line.split()[2].rstrip(":")
            break
        assert time.monotonic() < deadline
    assert job_id, "".join(seen)
    # Once it runs, Ctrl-C (SIGINT, what the terminal sends).
    while serve.client.get(f"/jobs/{job_id}").json()["status"] != "running":
        assert time.monotonic() < deadline
        time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    assert proc.wait(timeout=60) == 130, rest
    assert f"cancelled job {job_id}" in rest, rest
    job = serve.client.get(f"/jobs/{job_id}").json()
    assert job["cancel_requested"] is True, job
    assert not (Path(tmp_path) / "out").exists()
