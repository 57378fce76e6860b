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


def _setup_with_extras(checkout: Path, extras: str | None, python: str):
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "LASST_EXTRAS")}
    env["PYTHON"] = python
    if extras is not None:
        env["LASST_EXTRAS"] = extras
    return subprocess.run(["bash", "scripts/setup.sh", "--if-changed"], cwd=checkout, env=env,
                          capture_output=True, text=True, timeout=120)


def test_a_setup_with_more_extras_covers_fewer(checkout, bare_python):
    """`make serve` (the server extra) after `make test` (server and test) installs nothing;
    `make test` after `make serve` names the missing extra and installs."""
    stamp = checkout / ".lasst-setup.stamp"
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    fingerprint = subprocess.run(["bash", "scripts/setup.sh", "--fingerprint"], cwd=checkout,
                                 env={**env, "PYTHON": bare_python, "LASST_EXTRAS": "server,test"},
                                 capture_output=True, text=True, check=True).stdout
    stamp.write_text(fingerprint)
    served = _setup_with_extras(checkout, None, bare_python)
    assert served.stdout.startswith("setup: up to date"), served.stdout + served.stderr

    stamp.write_text(fingerprint.replace("extras server,test", "extras server"))
    tested = _setup_with_extras(checkout, "server,test", bare_python)
    assert "changed since the last setup: the extras (test)" in tested.stdout, tested.stdout
    assert tested.returncode != 0  # the bare interpreter has no pip: it tried to install


def _closure(requirement: str) -> set[str]:
    """The names of every distribution ``requirement`` pulls in, from the installed metadata."""
    from importlib.metadata import PackageNotFoundError, requires
    from packaging.requirements import Requirement

    seen: set[str] = set()
    pending = [(Requirement(requirement), ())]
    while pending:
        req, parent_extras = pending.pop()
        name = req.name.lower().replace("_", "-")
        key = name + "[" + ",".join(sorted(req.extras)) + "]"
        if key in seen:
            continue
        seen.add(key)
        try:
            listed = requires(req.name) or []
        except PackageNotFoundError:
            continue
        for line in listed:
            dep = Requirement(line)
            if dep.marker is None or any(dep.marker.evaluate({"extra": e}) for e in req.extras or [""]):
                if dep.marker is not None and not req.extras and "extra" in str(dep.marker):
                    continue
                pending.append((dep, tuple(req.extras)))
    return {k.split("[")[0] for k in seen}


def test_running_the_service_needs_no_test_tools():
    """What `make setup` installs (lasst with the server extra) pulls in none of the test extra's
    heavy tools; `make test` (server and test) does."""
    served = _closure("lasst[server]")
    assert {"fastapi", "celery", "sqlalchemy", "torch"} <= served, served
    assert not {"moto", "boto3", "cfn-lint", "docker", "pytest", "playwright"} & served, served
    assert {"moto", "boto3", "pytest", "playwright"} <= _closure("lasst[server,test]")
    text = (REPO / "scripts" / "setup.sh").read_text()
    assert "EXTRAS=${LASST_EXTRAS:-server}" in text
    assert "LASST_EXTRAS=server,test" in (REPO / "Makefile").read_text()
