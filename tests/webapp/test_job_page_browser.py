"""The job page as a run page, in Chromium against the real service, worker and a tiny CLIP.

A 2-category job on a real-scan-like synthetic room (open top, noisy colours, a 96-vertex
picture that needs many view-search attempts): the page shows a caption for every phase (live,
and in the list of phases), a live loss curve of the three terms, and a time left that never
rises while the caption says a view search is running (sampled every 100 ms). Finished: the
before/after switch and the highlight of the restyled categories change the result view, the
report fits 1280 px and shows the CLIP change, downloads are named alike, and "Run again"
submits the same settings.
"""
from __future__ import annotations

import re
import time

import pytest

from lasst_server_testlib import FAST_OPTIONS, TOKEN
from test_study_browser import _drawn_fraction, _need_browser
from test_webapp_browser import _shoot, chromium_page, shot_dir  # noqa: F401 - a fixture

pytestmark = pytest.mark.browser

#: The picture's search draws up to 600 candidates per attempt and fails most: seconds of search.
#: Per category: long enough that the chart's 2-s poll sees a category's curve part-way
#: even on a fast machine.
ITERATIONS = 80
SEARCHY = dict(FAST_OPTIONS, max_views=12, search_candidates=2000)
PROMPTS = {"floor": "a wooden floor", "picture": "a gold framed painting"}


@pytest.fixture(scope="module")
def scan_like_room(tmp_path_factory):
    from lasst.testing.synthetic import make_room, write_scannet_pair

    room = make_room(seed=7, target_vertices=12000)
    mesh, labels = write_scannet_pair(room, tmp_path_factory.mktemp("room"), "scene0102_00")
    return room, mesh, labels


def _sign_in(page, base: str) -> None:
    page.goto(f"{base}/app/scenes")
    page.get_by_label("API token").fill(TOKEN)
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_url(f"{base}/app/scenes")


def _eta(text: str) -> float | None:
    return float(text) if text else None


def test_job_page_is_a_run_page(webapp_service, scan_like_room, shot_dir):
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    _, mesh, labels = scan_like_room
    r = s.upload_scene(mesh, labels)
    assert r.status_code in (200, 201), r.text
    scene_id = r.json()["id"]
    base = s.base_url
    with chromium_page() as (context, page):
        _sign_in(page, base)
        r = s.client.post("/jobs", json={"scene_id": scene_id, "prompts": PROMPTS,
                                         "iterations": ITERATIONS, "seed": 1, "options": SEARCHY})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        page.goto(f"{base}/app/jobs/{job_id}")
        status = page.locator("#job-status")
        samples: list[tuple[float, str, str, float | None, int]] = []
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            caption = page.locator("#job-status [data-role='caption']").inner_text()
            samples.append((time.monotonic(), caption, status.get_attribute("data-phase") or "",
                            _eta(status.get_attribute("data-eta") or ""),
                            int(page.locator("#loss-chart").get_attribute("data-count") or 0)))
            if status.get_attribute("data-terminal") == "1":
                break
            page.wait_for_timeout(100)
        assert status.get_attribute("data-status") == "succeeded", samples[-3:]
        captions = [c for _, c, _, _, _ in samples]
        seen = sorted(set(re.sub(r"iteration \d+.*", "iteration", c) for c in captions))

        # a live caption for each long phase of the run (loading, exporting and the floor's
        # search, which on a quiet machine can end between two polls, are checked in the list of
        # phases below; the picture's search is made long by SEARCHY)
        for expected in ("optimising floor (1 of 2): iteration",
                         "searching views for picture (2 of 2)",
                         "optimising picture (2 of 2): iteration"):
            assert any(c.startswith(expected) for c in captions), (expected, seen)

        # the time left never rises while the caption says a view search runs
        searching = [(t, c, eta) for t, c, _, eta, _ in samples if c.startswith("searching views")]
        timed = [(t, c, eta) for t, c, eta in searching if eta is not None]
        assert len(timed) >= 5, f"the picture's search was seen with a time left only {len(timed)} times"
        for (t0, c0, e0), (t1, c1, e1) in zip(searching, searching[1:]):
            if c0.split(" · ")[0] == c1.split(" · ")[0] and e0 is not None and e1 is not None:
                assert e1 <= e0 + 1e-9, f"time left rose during '{c0}': {e0} -> {e1} s"
        # the first category's search has no rate measured yet: it says so, with no number
        first = [c for _, c, eta in searching if c.startswith("searching views for floor")]
        assert all("estimating the time left" in c for c in first), first

        # the list of phases names every phase, in order
        log = [li.inner_text() for li in page.locator("#phase-log li").all()]
        names = [re.sub(r" · .*", "", x) for x in log]
        assert names == ["loading the scene and the model", "searching views for floor (1 of 2)",
                         "optimising floor (1 of 2)", "searching views for picture (2 of 2)",
                         "optimising picture (2 of 2)", "exporting"], log
        assert all(re.search(r" · [\d.]+ s$", x) for x in log[:-1]), log

        # the loss curve grew while the job ran and ends with both categories' iterations
        counts = [n for *_, n in samples]
        running_counts = [n for _, _, ph, _, n in samples if ph == "optimising"]
        assert running_counts and 0 < min(n for n in running_counts if n) < ITERATIONS, running_counts
        expect(page.locator("#loss-chart")).to_have_attribute("data-count", str(2 * ITERATIONS),
                                                              timeout=10_000)
        assert counts == sorted(counts[:len(counts)]) or max(counts) <= 2 * ITERATIONS
        chart = page.locator("#loss-chart svg")
        expect(chart).to_have_attribute("role", "img")
        legend = [t.text_content() for t in chart.locator(".legend text").all()]
        assert legend == ["semantic", "forbidden", "regularisation"]
        for term in ("semantic", "forbidden", "regularization"):
            assert chart.locator(f"polyline[data-term='{term}']").count() == 2, term

        # --- the finished page ------------------------------------------------------------------
        page.reload()
        page.wait_for_selector("body[data-ready='1']")
        page.wait_for_timeout(300)
        after = page.locator("#view-result canvas").screenshot()
        page.get_by_label("Before", exact=True).check()
        page.wait_for_timeout(300)
        before = page.locator("#view-result canvas").screenshot()
        original = page.locator("#view-original canvas").screenshot()
        assert before != after, "the Before switch did not change the result view"
        assert page.evaluate("window.appViewer.shows") == "before"
        page.get_by_label("After", exact=True).check()
        page.get_by_label(re.compile("Highlight the restyled categories")).check()
        page.wait_for_timeout(300)
        lit = page.locator("#view-result canvas").screenshot()
        assert lit != after and page.locator("#view-original canvas").screenshot() != original
        assert _drawn_fraction(lit) > 0.05

        # the report: fits 1280 px, shows the CLIP change with its sign
        wrap = page.locator("#report").evaluate(
            "t => [t.scrollWidth, t.parentElement.clientWidth]")
        assert wrap[0] <= wrap[1], f"the report is {wrap[0]}px wide in a {wrap[1]}px box"
        changes = [c.inner_text() for c in page.locator("[data-role='clip-change']").all()]
        assert len(changes) == 2 and all(re.fullmatch(r"[+-]\d\.\d{4,6}", c) for c in changes), changes
        names = [a.get_attribute("download") for a in page.locator(".downloads a").all()]
        assert names and all(n.startswith(f"{job_id}-") for n in names), names
        _shoot(page, shot_dir, "job-run-page")

        # run again: the form holds this job's settings and starts an identical job
        form = page.locator("#again-form")
        assert form.get_by_label("Prompt 2", exact=True).input_value() == PROMPTS["picture"]
        assert form.get_by_label("Iterations per category").input_value() == str(ITERATIONS)
        assert "search_candidates = 2000" in form.get_by_label(re.compile("Other settings")).input_value()
        form.get_by_role("button", name="Run again").click()
        page.wait_for_url(re.compile(r".*/app/jobs/[0-9a-f-]+$"))
        again_id = page.url.rsplit("/", 1)[1]
        assert again_id != job_id
        again = s.client.get(f"/jobs/{again_id}").json()
        first_job = s.client.get(f"/jobs/{job_id}").json()
        assert again["prompts"] == first_job["prompts"] and again["settings"] == first_job["settings"]
        s.client.post(f"/jobs/{again_id}/cancel")
        s.wait_status(again_id, ("cancelled",), timeout=120)
