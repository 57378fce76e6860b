"""The wheel built from the repository serves everything, outside the repository.

The wheel is built as a user builds it (``pip wheel .``), installed into a new virtual environment
in a temporary directory, and ``lasst serve`` is started from there with the working directory
outside the checkout: the migrations run, every web asset (three.js and its add-ons, the viewer
and trial modules, Swagger UI, Redoc) is answered from inside the installed package, ``/healthz``
says the assets are there, and ``/docs`` and ``/redoc`` render in Chromium with every other host
blocked. The new environment borrows the test interpreter's installed dependencies through a
plain path entry (which runs none of their ``.pth`` files, so the checkout's editable ``lasst`` is
not importable there): only the wheel's own ``lasst``, ``server``, ``study_app`` and ``worker`` are.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "server"))
sys.path.insert(0, str(REPO / "tests" / "study_app"))
from lasst_server_testlib import free_port, stop_proc, wait_http  # noqa: E402
from study_fixtures import World  # noqa: E402
from test_apidocs import assert_docs_render_offline, only_the_service  # noqa: E402
from test_study_browser import CHROMIUM, CHROMIUM_ARGS  # noqa: E402
from test_study_pages_browser import _views_drawn  # noqa: E402

TOKEN = "wheel-token-0123456789"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    had_build_dir = (REPO / "build").exists()
    try:
        subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "--disable-pip-version-check", "-q", "-w", str(out), str(REPO)],
                       check=True, cwd=out, timeout=300)
    finally:
        if not had_build_dir:  # setuptools builds in the tree; leave the checkout as it was
            shutil.rmtree(REPO / "build", ignore_errors=True)
    (built,) = out.glob("lasst-*.whl")
    return built


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A new virtual environment holding the wheel; returns its python."""
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = Path(subprocess.check_output(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True).strip())
    (site / "borrowed-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q",
                    "--disable-pip-version-check", "--target", str(site), str(wheel)],
                   check=True, timeout=300)
    return py


def _outside_env(data: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("LASST_") and k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(LASST_DATA_DIR=str(data), LASST_API_TOKEN=TOKEN,
               LASST_CLIP_MODEL=str(data / "no-model"), HF_HUB_OFFLINE="1")
    return env


def test_wheel_carries_the_web_assets_and_migrations(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for expected in ("server/_bundled/node_modules/three/build/three.module.js",
                     "server/_bundled/node_modules/three/build/three.core.js",
                     "server/_bundled/node_modules/three/examples/jsm/controls/OrbitControls.js",
                     "server/_bundled/node_modules/three/examples/jsm/loaders/GLTFLoader.js",
                     "server/_bundled/node_modules/swagger-ui-dist/swagger-ui-bundle.js",
                     "server/_bundled/node_modules/redoc/bundles/redoc.standalone.js",
                     "server/_bundled/static/viewer.js", "server/_bundled/static/trial.js",
                     "server/_bundled/migrations/env.py", "server/_bundled/alembic.ini",
                     "server/_bundled/static/app/job_page.js", "study_app/templates/trial.html",
                     "study_app/web/templates/study.html"):
        assert expected in names, expected
    # Only what the pages load: not the whole of three.js's examples.
    jsm = [n for n in names if "/examples/jsm/" in n]
    assert len(jsm) < 20, jsm
    assert wheel.stat().st_size < 8 * 2**20, wheel.stat().st_size


def test_installed_wheel_imports_itself(installed, tmp_path):
    where = subprocess.check_output(
        [str(installed), "-c", "import lasst, server; print(lasst.__file__); print(server.__file__)"],
        text=True, cwd=tmp_path, env=_outside_env(tmp_path)).split()
    assert all(not p.startswith(str(REPO)) for p in where), where


@pytest.mark.browser
def test_lasst_serve_from_the_wheel_serves_every_page(installed, tmp_path):
    data = tmp_path / "data"
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = open(tmp_path / "serve.log", "wb")
    proc = subprocess.Popen([str(installed), "-m", "lasst", "serve", "--no-worker", "--host",
                             "127.0.0.1", "--port", str(port)],
                            cwd=tmp_path, env=_outside_env(data), stdout=log, stderr=subprocess.STDOUT)
    try:
        wait_http(url + "/healthz", proc=proc, timeout=120)
        health = httpx.get(url + "/healthz", timeout=10,
                           headers={"Authorization": f"Bearer {TOKEN}"}).json()
        assert health["assets"] == {"ok": True, "detail": None}, health
        for path in ("/study/vendor/three/build/three.module.js",
                     "/study/vendor/three/build/three.core.js",
                     "/study/vendor/three/jsm/controls/OrbitControls.js",
                     "/study/vendor/three/jsm/loaders/GLTFLoader.js",
                     "/study/vendor/three/jsm/utils/BufferGeometryUtils.js",
                     "/app/vendor/three/build/three.module.js",
                     "/study/static/viewer.js", "/study/static/trial.js",
                     "/app/lib/viewer.js", "/app/static/job_page.js",
                     "/docs/assets/swagger-ui-bundle.js", "/docs/assets/redoc.standalone.js",
                     "/app/login"):
            got = httpx.get(url + path, timeout=30)
            assert got.status_code == 200, (path, got.status_code, got.text[:200])
        assert_docs_render_offline(url)
        _a_trial_draws_both_rooms(url, data)
    finally:
        stop_proc(proc)
        log.close()
    text = (tmp_path / "serve.log").read_text(errors="replace")
    assert "not found" not in text and "missing" not in text, text
    assert json.loads(json.dumps(health))["status"] in ("ok", "degraded")


def _a_trial_draws_both_rooms(url: str, data: Path) -> None:
    """A study over two results of one room, stored beside the installed service's own data
    (its SQLite file and data directory), walked in Chromium with every other host blocked to
    its practice trial, whose three views draw the room."""
    from playwright.sync_api import sync_playwright
    from sqlalchemy import create_engine
    from sqlalchemy.orm import Session

    engine = create_engine(f"sqlite:///{data / 'lasst.sqlite3'}")
    with Session(engine) as session:
        world = World(session, data, {})
        scene = world.scene("scannet", seed=0)
        for prompts in ({"floor": "wooden floor"}, {"wall": "red brick wall"}):
            world.job(scene, prompts, sampling="lasst")
            world.job(scene, prompts, sampling="text2mesh")
    engine.dispose()
    made = httpx.post(f"{url}/studies", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60,
                      json={"name": "From the wheel", "group_size": 2, "groups_per_participant": 1,
                            "comparisons": [{"name": "Sampling", "setting_a": {"sampling": "lasst"},
                                             "setting_b": {"sampling": "text2mesh"}}]})
    assert made.status_code == 201, made.text
    sid = made.json()["id"]
    blocked: list[str] = []

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 800})
            context.route("**/*", only_the_service(url, blocked))
            page = context.new_page()
            page.set_default_timeout(120_000)
            page.goto(f"{url}/study/{sid}")
            page.get_by_role("button", name="I agree").click()
            page.wait_for_url(f"{url}/study/{sid}/instructions")
            page.wait_for_selector("body[data-ready='1']")
            _views_drawn(page, "the practice trial served by the wheel")
        finally:
            browser.close()
    assert blocked == [], blocked
