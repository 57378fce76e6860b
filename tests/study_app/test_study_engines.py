"""The participant pages in the two other engines: WebKitGTK (Debian's webkit2gtk-driver, its
WebKitWebDriver in an Xvfb display) and Firefox ESR (Debian's firefox-esr, driven through
Marionette by marionette-driver). One smoke walk each: consent -> practice -> two trials -> the
choices stored. Installed by scripts/install-other-browsers.sh; without it these tests fail
under LASST_REQUIRE_BROWSER=1 and are skipped otherwise (marked slow and engines: CI runs
them with -m engines where its budget allows, about a minute each on 2 cores).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import time

import httpx
import pytest

from study_fixtures import COMPARISONS, TOKEN
from test_study_browser import server  # noqa: F401  (uvicorn on the test database)

pytestmark = [pytest.mark.engines, pytest.mark.slow, pytest.mark.timeout(900)]
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TRIAL_JS = ("const c = document.getElementById('trial-config');"
            "return c && document.body.dataset.ready === '1' ? JSON.parse(c.textContent).trial : null")
MINIBROWSER = "/usr/lib/x86_64-linux-gnu/webkit2gtk-4.1/MiniBrowser"


def _need(*programs: str) -> None:
    missing = [p for p in programs if not (shutil.which(p) or os.path.isfile(p))]
    if missing:
        msg = f"{', '.join(missing)} not installed (bash scripts/install-other-browsers.sh)"
        if os.environ.get("LASST_REQUIRE_BROWSER") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _study(world, base: str) -> str:
    scene = world.scene("scannet", seed=0)
    for i in range(3):
        world.job(scene, {"floor": f"floor {i}"}, sampling="lasst")
        world.job(scene, {"floor": f"floor {i}"}, sampling="text2mesh")
    r = httpx.post(f"{base}/studies", headers=AUTH, timeout=60, json={
        "name": "Engines", "comparisons": [COMPARISONS[0]], "group_size": 3,
        "groups_per_participant": 1})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _walk(driver, base: str, sid: str) -> None:
    """consent -> practice -> two trials, through ``driver`` (go, click, wait_ready)."""
    driver.go(f"{base}/study/{sid}")
    driver.click("#agree")
    driver.wait_ready("practice")
    driver.click("#choose-left")
    driver.wait_for("#start-study:not([hidden])")
    driver.click("#start-study")
    token = None
    for i in range(3):
        # The next trial's page: a new token (the old page keeps data-ready until it goes).
        driver.wait_for("body[data-ready='1'] #progress-text")
        _wait(lambda: driver.trial() not in (None, token), f"trial {i + 1}", 120, lambda: token)
        token = driver.trial()
        if i < 2:
            driver.click("#choose-right" if i else "#choose-left")
    choices = httpx.get(f"{base}/studies/{sid}", headers=AUTH).json()["choices"]
    assert choices == 2


class W3C:
    """The few WebDriver (W3C) commands the walk needs, over HTTP."""

    def __init__(self, url: str, capabilities: dict):
        self.url = url
        r = httpx.post(f"{url}/session", json={"capabilities": {"alwaysMatch": capabilities}},
                       timeout=120)
        r.raise_for_status()
        self.session = f"{url}/session/{r.json()['value']['sessionId']}"

    def _call(self, method: str, path: str, body: dict | None = None):
        r = httpx.request(method, self.session + path, json=body, timeout=120)
        r.raise_for_status()
        return r.json()["value"]

    def script(self, js: str):
        return self._call("POST", "/execute/sync", {"script": js, "args": []})

    def go(self, url: str) -> None:
        self._call("POST", "/url", {"url": url})

    def click(self, css: str) -> None:
        self.wait_for(css)
        el = self._call("POST", "/element", {"using": "css selector", "value": css})
        self._call("POST", f"/element/{next(iter(el.values()))}/click", {})

    def wait_for(self, css: str, timeout: float = 120) -> None:
        _wait(lambda: self.script(f"return !!document.querySelector({css!r})"), css, timeout,
              lambda: self.script("const s = document.getElementById('status');"
                                  "return (s ? s.textContent : document.body.innerText.slice(0, 300))"))

    def wait_ready(self, what: str) -> None:
        self.wait_for("body[data-ready='1']")

    def trial(self):
        return self.script(TRIAL_JS)

    def close(self) -> None:
        httpx.delete(self.session, timeout=30)


def _wait(test, what: str, timeout: float, explain) -> None:
    deadline = time.monotonic() + timeout
    while not test():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} did not appear within {timeout:.0f} s: {explain()}")
        time.sleep(0.25)


def test_webkitgtk_walks_consent_practice_and_two_trials(world, server):  # noqa: F811
    _need("WebKitWebDriver", "Xvfb", MINIBROWSER)
    sid = _study(world, server)
    port = _free_port()
    with _xvfb() as display:
        driver_proc = subprocess.Popen(["WebKitWebDriver", f"--port={port}"],
                                       env={**os.environ, "DISPLAY": display},
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        driver = None
        try:
            _wait(lambda: _port_open(port), "WebKitWebDriver", 30, lambda: "")
            driver = W3C(f"http://127.0.0.1:{port}", {"webkitgtk:browserOptions": {
                "binary": MINIBROWSER, "args": ["--automation"]}})
            _walk(driver, server, sid)
        finally:
            if driver is not None:
                driver.close()
            driver_proc.terminate()
            driver_proc.wait(10)


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


class FirefoxDriver:
    def __init__(self, client):
        self.client = client

    def go(self, url: str) -> None:
        self.client.navigate(url)

    def wait_for(self, css: str, timeout: float = 180) -> None:
        _wait(lambda: self.client.execute_script(
            f"return !!document.querySelector({css!r})"), css, timeout,
            lambda: self.client.execute_script(
                "const s = document.getElementById('status');"
                "return (s ? s.textContent : document.body.innerText.slice(0, 300))"))

    def click(self, css: str) -> None:
        self.wait_for(css)
        self.client.find_element("css selector", css).click()

    def wait_ready(self, what: str) -> None:
        self.wait_for("body[data-ready='1']")

    def trial(self):
        return self.client.execute_script(TRIAL_JS)


def test_firefox_esr_walks_consent_practice_and_two_trials(world, server, tmp_path,  # noqa: F811
                                                          monkeypatch):
    _need("firefox-esr", "Xvfb")
    pytest.importorskip("marionette_driver", reason="pip install marionette-driver")
    from marionette_driver.marionette import Marionette

    sid = _study(world, server)
    # Headless Firefox has no GL context without a display: Xvfb gives it one (Mesa's llvmpipe).
    with _xvfb() as display:
        monkeypatch.setenv("DISPLAY", display)
        client = Marionette(host="127.0.0.1", port=_free_port(), bin=shutil.which("firefox-esr"),
                            gecko_log=str(tmp_path / "gecko.log"),
                            prefs={"webgl.force-enabled": True,
                                   "webgl.disable-fail-if-major-performance-caveat": True})
        try:
            client.start_session()
            _walk(FirefoxDriver(client), server, sid)
        finally:
            client.cleanup()


@contextlib.contextmanager
def _xvfb():
    display = f":{_free_port() % 1000 + 100}"
    proc = subprocess.Popen(["Xvfb", display, "-screen", "0", "1280x900x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1)
        yield display
    finally:
        proc.terminate()
        proc.wait(10)
