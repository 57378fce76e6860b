"""A whole group of 30 trials in headless Chromium against the real app served by uvicorn.

Debian's ``chromium`` (``/usr/bin/chromium``, or ``LASST_CHROMIUM``) driven by Playwright for
Python; WebGL runs on SwiftShader (no GPU). Skipped when no Chromium is installed, unless
``LASST_REQUIRE_BROWSER=1`` (as in ``.ci/run``), where that is a failure.
"""
from __future__ import annotations

import csv
import io
import json
import os
import random
import shutil
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import httpx
import pytest

from study_fixtures import TOKEN, build_two_comparison_world

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("LASST_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 # WebGL on the CPU: SwiftShader through ANGLE (newer Chromiums need the opt-in).
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
BACKGROUND = (232, 232, 232)  # #e8e8e8, BACKGROUND in static/viewer.js
AUTH = {"Authorization": f"Bearer {TOKEN}"}
GROUP = 30


def _need_browser():
    if not Path(CHROMIUM).is_file():
        msg = f"Chromium not found at {CHROMIUM} (apt-get install chromium chromium-driver)"
        if os.environ.get("LASST_REQUIRE_BROWSER") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    if not (ROOT / "node_modules" / "three" / "build" / "three.module.js").is_file():
        pytest.fail("three.js is not installed: run `npm ci` in the repository root")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server(study_env):
    port = _free_port()
    env = {**os.environ, **{k: v for k, v in study_env.items() if k.startswith("LASST_")}}
    log = open(study_env["data_dir"] / f"uvicorn-{port}.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "server.app:app", "--host", "127.0.0.1",
         "--port", str(port), "--log-level", "warning"],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        if proc.poll() is not None:
            log.flush()
            raise RuntimeError("uvicorn exited: " + Path(log.name).read_text()[-3000:])
        try:
            if httpx.get(f"{base}/study/static/study.css", timeout=2).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("uvicorn did not start within 60 s")
        time.sleep(0.2)
    yield base
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
    log.close()


def _drawn_fraction(png: bytes) -> float:
    from PIL import Image

    import numpy as np

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    diff = np.abs(img - np.array(BACKGROUND)).sum(axis=2)
    return float((diff > 24).mean())


def _shots(page) -> dict[str, bytes]:
    return {k: page.locator(f"#view-{k} canvas").screenshot() for k in ("original", "left", "right")}


def _config(page) -> dict:
    return json.loads(page.locator("#trial-config").text_content())


def answer_practice(page) -> None:
    """The instructions page after consent: its practice trial (not counted), then the study."""
    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
    assert page.locator("#progress-text").inner_text() == "Practice trial"
    page.get_by_role("button", name="Room A").click()
    with page.expect_navigation():
        page.get_by_role("link", name="Start the study").click()


@pytest.mark.slow  # the whole group of 30 in Chromium; one group's pages are in test_study_pages_browser
def test_browser_group_of_30(world, server):
    _need_browser()
    from playwright.sync_api import sync_playwright

    # 32 (scene, prompt set) contexts: a group of 30 takes one pair of each, no result twice.
    build_two_comparison_world(world, n_scenes=8, prompt_sets=4)   # 2 x 32 pairs
    comparisons = [
        {"name": "Sampling (LASST vs Text2Mesh)", "setting_a": {"sampling": "lasst"},
         "setting_b": {"sampling": "text2mesh"}},
        {"name": "Regularisation (HSV vs none)", "setting_a": {"regularization": "hsv"},
         "setting_b": {"regularization": "none"}},
    ]
    r = httpx.post(f"{server}/studies", headers=AUTH, timeout=60, json={
        "name": "Browser study", "group_size": GROUP, "groups_per_participant": 1,
        "comparisons": comparisons})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert len(r.json()["pairs"]) == 64

    rng = random.Random(30)
    clicked: dict[int, str] = {}
    tokens: list[str] = []
    console_errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 800})
            page.on("console", lambda m: console_errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: console_errors.append(str(e)))
            page.on("response", lambda resp: console_errors.append(f"{resp.status} {resp.url}")
                    if resp.status >= 400 else None)
            page.goto(f"{server}/study/{sid}?pid=browser-participant-1")
            page.get_by_role("button", name="I agree").click()
            answer_practice(page)
            for i in range(1, GROUP + 1):
                page.wait_for_selector("body[data-ready='1']", timeout=60_000)
                assert page.locator("#progress-text").inner_text().startswith(f"Trial {i} of {GROUP}")
                assert page.locator("#progress").get_attribute("value") == str(i - 1)
                cfg = _config(page)
                if i in (1, 2, GROUP // 2, GROUP):
                    shots = _shots(page)
                    for key, png in shots.items():
                        frac = _drawn_fraction(png)
                        assert frac > 0.05, f"trial {i}: viewport {key} drew {frac:.1%} non-background"
                if i == 1:
                    if os.environ.get("LASST_STUDY_SCREENSHOT_DIR"):
                        page.screenshot(path=str(Path(os.environ["LASST_STUDY_SCREENSHOT_DIR"])
                                                 / "trial.png"))
                    _check_orbit_sync_and_reset(page)
                if i == GROUP // 2:
                    # Reload in the middle: the same open trial comes back.
                    page.reload()
                    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
                    assert _config(page)["trial"] == cfg["trial"]
                    assert page.locator("#progress-text").inner_text().startswith(f"Trial {i} of")
                tokens.append(cfg["trial"])
                side = rng.choice(["left", "right"])
                clicked[i] = side
                name = "Room A" if side == "left" else "Room B"
                with page.expect_navigation():
                    if i == 3:
                        page.get_by_role("button", name=name).dblclick()  # idempotent
                    else:
                        page.get_by_role("button", name=name).click()
            page.wait_for_selector("#completion-code")
            assert page.locator("#completion-code").inner_text().strip()
            # Returning after the end stays at the end page.
            page.goto(f"{server}/study/{sid}?pid=browser-participant-1")
            page.wait_for_selector("#completion-code")
        finally:
            browser.close()
    assert not console_errors, console_errors
    assert len(set(tokens)) == GROUP

    text = httpx.get(f"{server}/studies/{sid}/choices.csv", headers=AUTH).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == GROUP
    assert Counter((r["group"], r["trial"]) for r in rows) == Counter(
        ("1", str(i)) for i in range(1, GROUP + 1))
    for r in rows:
        assert r["chosen_side"] == clicked[int(r["trial"])]
        assert r["chosen_setting"] == (r["left_setting"] if r["chosen_side"] == "left"
                                       else r["right_setting"])
        assert r["participant"] and r["external_id"] == "browser-participant-1"
        assert int(r["response_ms"]) > 0
    assert {r["comparison"] for r in rows} == {c["name"] for c in comparisons}

    table = list(csv.DictReader(io.StringIO(
        httpx.get(f"{server}/studies/{sid}/results.csv", headers=AUTH).text)))
    assert [t["comparison"] for t in table] == [c["name"] for c in comparisons]
    for t in table:
        for ds in ("scannet", "scenenn", "all"):
            mine = [r for r in rows if r["comparison"] == t["comparison"]
                    and (ds == "all" or r["dataset"] == ds)]
            k = sum(int(r["chose_a"]) for r in mine)
            assert int(t[f"{ds}_n"]) == len(mine)
            assert int(t[f"{ds}_k"]) == k
            if mine:
                assert float(t[f"{ds}_rate_a"]) == pytest.approx(k / len(mine))
                lo, hi = float(t[f"{ds}_ci_low"]), float(t[f"{ds}_ci_high"])
                assert lo <= k / len(mine) <= hi
                assert 0 < float(t[f"{ds}_p_value"]) <= 1
    assert sum(int(t["all_n"]) for t in table) == GROUP


def _drag(page, selector: str, dx: float, dy: float, steps: int = 8) -> None:
    """Press the mouse in the middle of ``selector``, move it by (dx, dy) in ``steps``, release."""
    box = page.locator(selector).bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + dx, cy + dy, steps=steps)
    page.mouse.up()


def _check_orbit_sync_and_reset(page):
    """Dragging one viewport moves all three while synced; Reset view restores the start."""
    before = _shots(page)
    _drag(page, "#view-original canvas", 120, 30)
    page.wait_for_timeout(100)
    after = _shots(page)
    for key in before:
        assert before[key] != after[key], f"viewport {key} did not follow the drag"
    page.get_by_role("button", name="Reset view").click()
    page.wait_for_timeout(100)
    reset = _shots(page)
    for key in before:
        assert _drawn_fraction(reset[key]) == pytest.approx(_drawn_fraction(before[key]), abs=0.01)
    # Unsynced: only the dragged viewport moves.
    page.locator("#sync").uncheck()
    _drag(page, "#view-original canvas", -100, 0, steps=6)
    page.wait_for_timeout(100)
    moved = _shots(page)
    assert moved["original"] != reset["original"]
    assert moved["left"] == reset["left"] and moved["right"] == reset["right"]
    page.locator("#sync").check()
    page.get_by_role("button", name="Reset view").click()


def test_browser_phone_fits_and_start_view_frames_the_room(world, server):
    """At 390 x 844 the trial fits down to the buttons without scrolling; the start view shows
    the whole room in every viewport on a wide, a square-ish and a tall window; the response
    time of a trial keeps counting across a reload."""
    _need_browser()
    from playwright.sync_api import sync_playwright

    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)   # 2 pairs
    r = httpx.post(f"{server}/studies", headers=AUTH, timeout=60, json={
        "name": "Phone", "group_size": 2, "groups_per_participant": 1,
        "comparisons": [{"name": "Sampling", "setting_a": {"sampling": "lasst"},
                         "setting_b": {"sampling": "text2mesh"}}]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 390, "height": 844}, device_scale_factor=1)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{server}/study/{sid}")
            page.get_by_role("button", name="I agree").click()
            answer_practice(page)
            page.wait_for_selector("body[data-ready='1']", timeout=60_000)
            assert page.evaluate("window.scrollY") == 0
            for sel in ("#choose-left", "#choose-right", "#view-original canvas",
                        "#view-left canvas", "#view-right canvas"):
                box = page.locator(sel).bounding_box()
                assert box["y"] >= 0 and box["y"] + box["height"] <= 844, (sel, box)
                assert box["x"] >= 0 and box["x"] + box["width"] <= 390, (sel, box)
            assert page.locator("#view-left canvas").bounding_box()["height"] > \
                page.locator("#view-left canvas").bounding_box()["width"]   # a tall canvas
            framing = page.evaluate("window.studyViewer.framing()")
            assert max(framing) <= 1.0, framing
            for key, png in _shots(page).items():
                assert _drawn_fraction(png) > 0.05, key
            for size in ({"width": 1400, "height": 500}, {"width": 900, "height": 1000},
                         {"width": 390, "height": 844}):
                page.set_viewport_size(size)
                page.wait_for_timeout(300)
                framing = page.evaluate("window.studyViewer.framing()")
                assert max(framing) <= 1.0, (size, framing)
            # Shown, then reloaded 1.5 s later: the response time counts from the first showing.
            page.wait_for_timeout(1500)
            page.reload()
            page.wait_for_selector("body[data-ready='1']", timeout=60_000)
            with page.expect_navigation():
                page.get_by_role("button", name="Room A").click()
        finally:
            browser.close()
    assert not errors, errors
    rows = list(csv.DictReader(io.StringIO(
        httpx.get(f"{server}/studies/{sid}/choices.csv", headers=AUTH).text)))
    assert len(rows) == 1 and int(rows[0]["response_ms"]) >= 1500
