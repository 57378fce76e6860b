"""A small-pool design, end to end in Chromium: the design warning with its numbers before the
study opens (API dry run and the web app's study page) and its fix (fewer groups), then one
participant through practice and a group on an 89,000-vertex room, with every byte measured
from Chromium's network log.

The pool: one room, four prompt sets, a base job and two variants per prompt set; two
comparisons (base vs each variant) share every base, so 8 pairs show 12 distinct results. Groups
of 4 (+1 catch trial) can hold each result at most once only by taking one pair per prompt set;
a draw that ignores the results shows a base twice in a group almost always.
"""
from __future__ import annotations

import csv
import io
import re
import time
from collections import Counter, defaultdict

import httpx
import pytest

from study_fixtures import COMPARISONS, TOKEN
from test_study_browser import (CHROMIUM, CHROMIUM_ARGS, _config, _need_browser,  # noqa: F401
                                answer_practice, server)

# About 5 minutes on 2 shared cores (SwiftShader draws three 89k-vertex views per trial).
pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.timeout(1800)]

AUTH = {"Authorization": f"Bearer {TOKEN}"}
VERTICES = 89_000
PROMPTS = [{"floor": "a wooden floor"}, {"wall": "red brick wall"},
           {"sofa": "a green velvet sofa"}, {"floor": "marble floor", "wall": "blue wall"}]
MB = 1_000_000


def _pool(world):
    scene = world.scene("scannet", seed=3, target_vertices=VERTICES)
    for p in PROMPTS:
        world.job(scene, p, sampling="lasst", regularization="hsv")
        world.job(scene, p, sampling="text2mesh", regularization="hsv")
        world.job(scene, p, sampling="lasst", regularization="none")
    return scene


class NetworkLog:
    """Bytes Chromium received per request (``Network.loadingFinished``'s encodedDataLength:
    headers and body as sent), leaving out what its cache served."""

    def __init__(self, page):
        self.urls, self.cached, self.done = {}, set(), []
        cdp = page.context.new_cdp_session(page)
        cdp.on("Network.requestWillBeSent",
               lambda e: self.urls.__setitem__(e["requestId"], e["request"]["url"]))
        cdp.on("Network.requestServedFromCache", lambda e: self.cached.add(e["requestId"]))
        cdp.on("Network.responseReceived", lambda e: self.cached.add(e["requestId"])
               if e["response"].get("fromDiskCache") or e["response"].get("fromPrefetchCache")
               else None)
        cdp.on("Network.loadingFinished",
               lambda e: self.done.append((e["requestId"], e["encodedDataLength"])))
        cdp.send("Network.enable")

    def mark(self) -> int:
        return len(self.done)

    def since(self, mark: int) -> list[tuple[str, int]]:
        return [(self.urls.get(r, "?"), n) for r, n in self.done[mark:] if r not in self.cached]


def test_small_pool_design_no_repeats_balanced_sides_and_light_trials(world, server):  # noqa: F811
    _need_browser()
    from playwright.sync_api import sync_playwright

    _pool(world)
    spec = {"name": "Small pool", "group_size": 4, "groups_per_participant": 2,
            "catch_trials": 1, "comparisons": COMPARISONS}
    # Before anything opens: the dry run names the pool and the repeats to expect.
    dry = httpx.post(f"{server}/studies?dry_run=true", headers=AUTH, json=spec, timeout=120).json()
    repeats = dry["design"]["repeats"]
    assert (repeats["pairs"], repeats["distinct_results"]) == (8, 12)
    # Group 2 shows the 4 bases again, and its catch trial and group 1's can only use results
    # of the other group: 6 repeated showings, all in the second group.
    assert repeats["group_trials"] == [4, 4] and repeats["repeats_per_participant"] == 6
    warning = next(w for w in dry["design"]["warnings"] if "repeated showings" in w)
    assert "12 distinct results" in warning and "expect 6 repeated showings" in warning
    assert "fewer groups" in warning
    r = httpx.post(f"{server}/studies", headers=AUTH, json={**spec, "status": "paused"},
                   timeout=120)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert warning in r.json()["design"]["warnings"]

    frames: list[dict] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            # The researcher reads the warning on the study page and opens the study there.
            admin = browser.new_page()
            admin.goto(f"{server}/app/login")
            admin.fill("input[name=token]", TOKEN)
            admin.locator("form button[type=submit]").first.click()
            admin.goto(f"{server}/app/studies/{sid}")
            assert warning in admin.locator("#design-warnings").inner_text()
            assert "12 distinct results" in admin.locator("#design-numbers").inner_text()
            assert admin.locator("#study-status").inner_text() == "paused"
            # What the warning proposes: fewer groups. Then no result repeats for anyone.
            admin.fill("#groups-per-participant", "1")
            admin.get_by_role("button", name="Save the settings").click()
            admin.wait_for_selector("#design-saved")
            assert admin.locator("#design-ok").count() == 1
            admin.get_by_role("button", name="Open").click()
            admin.wait_for_load_state()
            assert admin.locator("#study-status").inner_text() == "open"

            context = browser.new_context(viewport={"width": 1200, "height": 800})
            page = context.new_page()
            net = NetworkLog(page)
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("response", lambda resp: errors.append(f"{resp.status} {resp.url}")
                    if resp.status >= 400 else None)
            start = net.mark()
            page.goto(f"{server}/study/{sid}")
            page.get_by_role("button", name="I agree").click()
            try:
                t0 = time.monotonic()
                page.wait_for_selector("body[data-ready='1']", timeout=300_000)
                print(f"practice drawn after {time.monotonic() - t0:.1f} s")
                answer_practice(page)
            except Exception:
                raise AssertionError(f"{errors} {page.locator('#status').inner_text()}")
            frames.append({"what": "consent and practice", "bytes": net.since(start)})
            while True:
                mark = net.mark()
                page.wait_for_load_state()
                if page.locator("#completion-code").count():
                    break
                if page.get_by_role("button", name="Continue").count():
                    with page.expect_navigation():
                        page.get_by_role("button", name="Continue").click()
                    frames.append({"what": "break", "bytes": net.since(mark)})
                    continue
                page.wait_for_selector("body[data-ready='1']", timeout=120_000)
                page.wait_for_timeout(300)  # the last loadingFinished events
                frames.append({"what": "trial", "cfg": _config(page), "bytes": net.since(mark)})
                with page.expect_navigation():
                    page.get_by_role("button", name="Room A").click()
        finally:
            browser.close()
    assert not errors, errors

    # --- the draw: no result twice in a group, each comparison's sides within +-1 -------------
    detail = httpx.get(f"{server}/studies/{sid}", headers=AUTH).json()
    pair_of = {p["id"]: p for p in detail["pairs"]}
    rows = list(csv.DictReader(io.StringIO(
        httpx.get(f"{server}/studies/{sid}/choices.csv", headers=AUTH).text)))
    assert len(rows) == 5 and Counter(r["group"] for r in rows) == {"1": 5}
    shown, sides = defaultdict(list), defaultdict(lambda: [0, 0])
    for r in rows:
        pair = pair_of[int(r["pair"])]
        shown[r["group"]] += [j for j in (r["left_job"], r["right_job"]) if j]
        if r["is_catch"] == "0":
            sides[(r["group"], r["comparison"])][r["left_job"] != pair["job_a"]] += 1
    for group, results in shown.items():
        assert len(results) == len(set(results)) == 9, (group, Counter(results))
    for key, (a_left, a_right) in sides.items():
        assert abs(a_left - a_right) <= 1, (key, a_left, a_right)

    # --- what the participant downloaded ---------------------------------------------------------
    trials = [f for f in frames if f["what"] == "trial"]
    assert len(trials) == 5
    assert len({f["cfg"]["room"] for f in trials}) == 1
    room_fetches = [n for f in frames for url, n in f["bytes"] if "/room/" in url]
    assert len(room_fetches) == 1, room_fetches   # once for the practice and every trial
    per_trial = [sum(n for _, n in f["bytes"]) for f in trials]
    first = sum(n for _, n in frames[0]["bytes"])  # consent, practice: the page code, the room
    later = per_trial[1:]
    per_group_of_30 = first + per_trial[0] + 29 * max(later)
    print(f"\n{VERTICES} vertices: consent+practice {first / MB:.2f} MB (room "
          f"{room_fetches[0] / MB:.2f} MB), trials {[round(b / MB, 3) for b in per_trial]} MB, "
          f"all {sum(per_trial) / MB:.2f} MB; a group of 30 with the practice: at most "
          f"{per_group_of_30 / MB:.1f} MB")
    assert max(later) <= 1 * MB, later
    assert per_group_of_30 <= 40 * MB
    colours = [n for f in trials for url, n in f["bytes"] if "/colors/" in url]
    assert len(colours) == 10 and max(colours) - min(colours) == 0
    assert min(colours) >= 3 * VERTICES * 0.95
    assert re.fullmatch(r"/study/[0-9a-f-]+/colors/[0-9a-f]{32}\.bin",
                        trials[0]["cfg"]["colors"]["left"])
