"""`lasst serve` / `lasst worker` come from the service's `lasst.commands` entry points; without
the service, `lasst serve` says in one line what to install and exits non-zero."""
from __future__ import annotations

import os
import subprocess
import sys

from lasst_server_testlib import REPO


def _lasst(args: list[str], pythonpath: list[str], prelude: str = "") -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LASST_")}
    # The given metadata first, and not run from the checkout (`-c` puts the working directory
    # first on sys.path): it must win over the checkout's own lasst.egg-info, which an editable
    # install leaves in the repository, entry points included.
    env["PYTHONPATH"] = os.pathsep.join([*pythonpath, str(REPO)])
    code = f"import sys\n{prelude}\nfrom lasst.cli import main\nsys.exit(main({args!r}))\n"
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=pythonpath[0],
                          capture_output=True, text=True, timeout=120)


def test_serve_and_worker_are_found_through_the_entry_points(service_metadata):
    for command in ("serve", "worker"):
        r = _lasst([command, "--help"], [str(service_metadata)])
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith(f"usage: lasst {command}"), r.stdout


def test_without_the_service_packages_one_line_names_the_extra(service_metadata):
    # The entry point is registered but the service's dependencies are not installed.
    blocked = "sys.modules['celery'] = None; sys.modules['fastapi'] = None"
    r = _lasst(["serve", "--port", "1"], [str(service_metadata)], blocked)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'lasst[server]'" in lines[0], r.stderr


def test_without_the_entry_point_one_line_names_the_extra(tmp_path):
    # lasst's metadata without the service's entry points (lasst installed without it).
    info = tmp_path / "lasst.egg-info"
    info.mkdir()
    (info / "PKG-INFO").write_text("Metadata-Version: 2.1\nName: lasst\nVersion: 0.1.0\n")
    for command in ("serve", "worker"):
        r = _lasst([command], [str(tmp_path)])
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "pip install 'lasst[server]'" in lines[0], r.stderr
        assert "not installed" in lines[0]
