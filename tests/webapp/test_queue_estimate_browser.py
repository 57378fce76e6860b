"""A second job's place in the queue while one runs, and an estimate that holds: in Chromium
against the real service, PostgreSQL, Redis, one Celery worker and a tiny CLIP.

Measured runs on a room give the estimator its figures; of two more jobs like it, the second
waits behind the first: its page says it is next in line behind one running job, with the basis
on hover, and the run time the service expected for it is within 25 % of the time it ran. Its
page then shows the outcome in place.
"""
from __future__ import annotations

import datetime as dt
import time

import pytest

from lasst_server_testlib import FAST_OPTIONS
from test_job_page_browser import _sign_in
from test_study_browser import _need_browser
from test_webapp_browser import chromium_page

# Slow: it times several runs to hold the estimate within 25 %, which a loaded machine's
# timing noise can break (`make test-all` runs it); the in-place result is also covered by
# test_webapp_browser.py in the default suite.
pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def queue_room(tmp_path_factory):
    from lasst.testing.synthetic import make_room, write_scannet_pair

    room = make_room(seed=11, target_vertices=5000)
    return write_scannet_pair(room, tmp_path_factory.mktemp("room"), "scene0103_00")


def _wait(client, job_id: str, pred, timeout: float = 240) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/jobs/{job_id}").json()
        if pred(job):
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} never got there: {job}")


def _ran_s(job: dict) -> float:
    return (dt.datetime.fromisoformat(job["finished_at"])
            - dt.datetime.fromisoformat(job["started_at"])).total_seconds()


def test_queue_place_and_an_estimate_that_holds(webapp_service, queue_room, small_room):
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    # the worker's first job loads CLIP, which it keeps: a warm-up on a room of another size
    # (which the estimate of this room's jobs does not use)
    r = s.upload_scene(*small_room[1:])
    warm = s.client.post("/jobs", json={"scene_id": r.json()["id"], "iterations": 2,
                                        "prompts": {"floor": "a floor"}, "options": FAST_OPTIONS})
    _wait(s.client, warm.json()["id"], lambda j: j["finished_at"], timeout=300)
    mesh, labels = queue_room
    r = s.upload_scene(mesh, labels)
    assert r.status_code in (200, 201), r.text
    body = {"scene_id": r.json()["id"], "prompts": {"floor": "a wooden floor",
                                                    "wall": "a brick wall"},
            "iterations": 40, "seed": 1, "options": FAST_OPTIONS}
    # three measured runs: the estimate is their median, so the first one on this room, which
    # also compiles the kernels for its size, does not decide
    for seed in (1, 4, 5):
        measured = s.client.post("/jobs", json={**body, "seed": seed}).json()["id"]
        done = _wait(s.client, measured, lambda j: j["finished_at"])
        assert done["status"] == "succeeded", done

    first = s.client.post("/jobs", json={**body, "seed": 2}).json()["id"]
    second = s.client.post("/jobs", json={**body, "seed": 3}).json()
    assert second["status"] == "queued"
    with chromium_page() as (context, page):
        _sign_in(page, s.base_url)
        page.goto(f"{s.base_url}/app/jobs/{second['id']}")
        page.evaluate("window.__sameDocument = 'yes'")
        _wait(s.client, first, lambda j: j["status"] == "running")
        queued = s.client.get(f"/jobs/{second['id']}").json()
        assert queued["status"] == "queued", queued
        place = queued["queue"]
        assert (place["position"], place["ahead"]) == (1, 1), place
        assert "1 running and 0 queued ahead" in place["basis"], place
        expected_s = place["estimated_seconds"]

        caption = page.locator("#job-status [data-role='caption']")
        expect(caption).to_contain_text("next to start (1 job ahead)", timeout=10_000)
        expect(caption).to_contain_text("starts in about")
        assert "1 running and 0 queued ahead" in caption.get_attribute("title")
        assert "view search" in caption.get_attribute("title")
        assert caption.get_attribute("data-queue-position") == "1"

        listed = s.client.get("/jobs", params={"status": "queued"}).json()["items"]
        assert [j["queue"]["position"] for j in listed] == [1]

        ran = _wait(s.client, second["id"], lambda j: j["finished_at"], timeout=300)
        assert ran["status"] == "succeeded", ran
        assert ran["queue"] is None
        real_s = _ran_s(ran)
        assert abs(expected_s - real_s) <= 0.25 * real_s, (
            f"expected {expected_s:.1f} s, ran {real_s:.1f} s (measured run: "
            f"{_ran_s(done):.1f} s; basis: {place['basis']})")

        page.wait_for_selector("body[data-ready='1']", timeout=30_000)
        assert page.evaluate("window.__sameDocument") == "yes", "the page was reloaded"
