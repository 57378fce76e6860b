"""`scripts/setup.sh --if-changed` (what `make serve` and `make test` run): nothing to install while
pyproject.toml, package-lock.json and scripts/system-packages.txt are as at the last complete
setup; the whole setup, step by step, naming what changed, otherwise. Run on a copy of those files
with an interpreter that cannot install anything (a virtual environment without pip where
nothing is to be installed, a missing one where the setup must start and stop at once)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MISSING_PYTHON = "/nonexistent/lasst-test/bin/python"


@pytest.fixture
def checkout(tmp_path) -> Path:
    d = tmp_path / "checkout"
    (d / "scripts").mkdir(parents=True)
    for name in ("pyproject.toml", "package.json", "package-lock.json"):
        shutil.copy(REPO / name, d / name)
    for name in ("setup.sh", "system-packages.txt", "apt-install.sh"):
        shutil.copy(REPO / "scripts" / name, d / "scripts" / name)
    (d / "node_modules").symlink_to(REPO / "node_modules")
    return d


@pytest.fixture
def bare_python(tmp_path) -> str:
    """An interpreter of a virtual environment without pip: should the script ever install where
    it must not, it fails instead of changing the interpreter the tests run on."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "venv")],
                   check=True, timeout=120)
    return str(tmp_path / "venv" / "bin" / "python")


def setup(checkout: Path, *args: str, python: str = MISSING_PYTHON):
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    env["PYTHON"] = python
    return subprocess.run(["bash", "scripts/setup.sh", *args], cwd=checkout, env=env,
                          capture_output=True, text=True, timeout=120)


def test_unchanged_installs_nothing(checkout, bare_python):
    stamp = checkout / ".lasst-setup.stamp"
    stamp.write_text(setup(checkout, "--fingerprint", python=bare_python).stdout)
    t0 = time.monotonic()
    proc = setup(checkout, "--if-changed", python=bare_python)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("setup: up to date"), proc.stdout
    assert "[1/4]" not in proc.stdout and "pip" not in proc.stdout + proc.stderr
    assert time.monotonic() - t0 < 30
    assert stamp.read_text() == setup(checkout, "--fingerprint", python=bare_python).stdout


@pytest.mark.parametrize("edit, named", [
    ("pyproject.toml", "pyproject.toml"),
    ("package-lock.json", "package-lock.json"),
    ("scripts/system-packages.txt", "scripts/system-packages.txt"),
])
def test_a_changed_file_runs_the_whole_setup_naming_it(checkout, edit, named):
    stamp = checkout / ".lasst-setup.stamp"
    stamp.write_text(setup(checkout, "--fingerprint", python=MISSING_PYTHON).stdout)
    with open(checkout / edit, "a") as fh:
        fh.write("\n" if edit.endswith(".json") else "# changed\n")
    proc = setup(checkout, "--if-changed", python=MISSING_PYTHON)
    lines = proc.stdout.splitlines()
    assert lines[0] == f"setup: changed since the last setup: {named}: installing", lines
    assert lines[1].startswith("setup: [1/4] Debian packages"), lines
    assert any(x.startswith("setup: [2/4] Python environment") for x in lines), lines
    # The interpreter does not exist: the setup stops there, and records no setup.
    assert proc.returncode == 1 and f"{MISSING_PYTHON} does not exist" in proc.stderr
    assert not stamp.exists()


def test_no_record_runs_the_whole_setup(checkout):
    proc = setup(checkout, "--if-changed", python=MISSING_PYTHON)
    assert proc.stdout.startswith("setup: no complete setup is recorded"), proc.stdout
    assert proc.returncode == 1


def test_make_serve_sets_up_only_if_changed():
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    # --no-print-directory: under `make test` this make is nested and would name its directory
    out = subprocess.run(["make", "--no-print-directory", "-n", "serve", "PYTHON=python3"],
                         cwd=REPO, capture_output=True, text=True, timeout=60).stdout.splitlines()
    assert out[0] == "bash scripts/setup.sh --if-changed", out
    assert out[1].endswith("-m lasst serve --host 127.0.0.1 --port 8000"), out
    full = subprocess.run(["make", "--no-print-directory", "-n", "setup", "PYTHON=python3"], cwd=REPO,
                          capture_output=True, text=True, timeout=60).stdout.splitlines()
    assert full == ["bash scripts/setup.sh"], full
