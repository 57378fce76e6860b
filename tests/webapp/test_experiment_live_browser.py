"""An experiment's page while it runs and after, in Chromium against the real service (a
worker, PostgreSQL, Redis, a tiny CLIP): base + one variant at two seeds.

* While it runs, without a reload: the gallery holds a place for each variant and fills it as
  its job finishes, the time left is the one estimator's (its basis on hover) and falls, Table 2
  and the spread over seeds appear in place.
* The seed picker: choosing seed 1 shows seed 1's results (its jobs' meshes and loss curves),
  the address keeps the choice, and each variant's spread over the two seeds sits beside
  Table 2 to fixed decimals.
"""
from __future__ import annotations

import re

import pytest

from experiment_rooms import OPTIONS, write_rooms
from test_job_page_browser import _sign_in
from test_study_browser import _need_browser
from test_webapp_browser import _shoot, chromium_page, shot_dir  # noqa: F401 - a fixture

pytestmark = pytest.mark.browser

VARIANTS = ("base", "regularization=rgb")

# Logged in the page on every change of the gallery or the time left: what the test reads back.
RECORDER = """() => {
  window.__sameDocument = 'yes';
  window.__log = [];
  const eta = document.querySelector('#experiment-status [data-role="eta"]');
  const note = () => window.__log.push({
    terminal: document.getElementById('experiment-status').dataset.terminal,
    results: [...document.querySelectorAll('#gallery-tiles figure.view[data-job]')]
      .filter((f) => f.querySelector('canvas')).map((f) => f.dataset.variant),
    pending: document.querySelectorAll('#gallery-tiles [data-role="pending"]').length,
    eta: eta.dataset.seconds === undefined ? null : Number(eta.dataset.seconds),
    basis: eta.title, text: eta.textContent });
  new MutationObserver(note).observe(document.getElementById('gallery-tiles'), { childList: true, subtree: true });
  new MutationObserver(note).observe(eta, { attributes: true, characterData: true, childList: true, subtree: true });
  note();
}"""


@pytest.fixture(scope="module")
def two_seeds(webapp_service, tmp_path_factory):
    s = webapp_service
    room = write_rooms(tmp_path_factory.mktemp("rooms"))["a"]
    r = s.upload_scene(room["mesh"], room["labels"], dataset="scannet")
    assert r.status_code in (200, 201), r.text
    scene = r.json()["id"]
    # a long job holds the worker while the page opens, so every job of the experiment waits
    blocker = s.post_job(scene, {"floor": "a long run"}, iterations=5000)
    assert blocker.status_code == 202, blocker.text
    r = s.client.post("/experiments", json={
        "name": "two seeds", "runs": [{"scene_id": scene, "prompts": {"floor": "wooden floor"}}],
        "variants": {"base": {}, "regularization=rgb": {"regularization": "rgb"}},
        "seeds": [0, 1], "iterations": 2, "options": dict(OPTIONS)})
    assert r.status_code == 202, r.text
    yield {"experiment": r.json(), "blocker": blocker.json()["id"]}
    s.client.post(f"/jobs/{blocker.json()['id']}/cancel")


def test_gallery_fills_as_jobs_finish_without_a_reload(webapp_service, two_seeds, shot_dir):  # noqa: F811
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    exp = two_seeds["experiment"]
    eid = exp["id"]
    with chromium_page() as (_, page):
        _sign_in(page, s.base_url)
        page.goto(f"{s.base_url}/app/experiments/{eid}")
        page.evaluate(RECORDER)
        # every job waits: a place per variant, no result yet, the time left with its basis
        tiles = page.locator("#gallery-tiles figure.view")
        expect(tiles).to_have_count(1 + len(VARIANTS))
        expect(tiles.locator("figcaption")).to_have_text(["Original", *VARIANTS])
        expect(page.locator("#gallery-tiles [data-role='pending']")).to_have_count(len(VARIANTS))
        eta = page.locator("#experiment-status [data-role='eta']")
        expect(eta).to_have_text(re.compile(r"^about \d"))
        assert "queued" in eta.get_attribute("title"), eta.get_attribute("title")
        expect(page.locator("#table2-empty")).to_be_visible()
        page.wait_for_function("() => window.appGallery.polls >= 2")

        s.client.post(f"/jobs/{two_seeds['blocker']}/cancel")   # the experiment's jobs start
        expect(page.locator("#experiment-status [data-role='status']")).to_have_text(
            "Done", timeout=300_000)
        expect(eta).to_have_text("finished")
        page.wait_for_selector("body[data-gallery-ready='1']")
        page.wait_for_selector("body[data-losses-ready='1']")
        log = page.evaluate("window.__log")
        assert page.evaluate("window.__sameDocument") == "yes", "the page was reloaded"

        # a result was shown while another variant's job still ran or waited
        partial = [e for e in log if e["terminal"] == "0" and e["results"]
                   and len(e["results"]) < len(VARIANTS)]
        assert partial, log
        # at the end: every variant's result at seed 0, with its loss curve
        seed0 = {c["variant"]: c["job_id"] for c in exp["cells"] if c["seed"] == 0}
        for variant in VARIANTS:
            fig = page.locator(f"#gallery-tiles figure.view[data-variant='{variant}']")
            expect(fig).to_have_attribute("data-job", seed0[variant])
            expect(fig.locator("canvas")).to_have_count(1)
            expect(fig.locator("svg.loss-chart")).to_have_count(1)
        expect(page.locator("#gallery-tiles [data-role='pending']")).to_have_count(0)
        # the time left fell as jobs finished, with the same basis the queue gives
        etas = [e["eta"] for e in log if e["eta"] is not None]
        assert len(etas) >= 2 and etas[-1] < etas[0], log
        assert all(e["basis"].startswith("Until the last of its jobs ends") for e in log
                   if e["eta"] is not None), log
        # Table 2 and the spread over seeds came in place
        expect(page.locator("#table2 tbody tr")).to_have_count(len(VARIANTS))
        expect(page.locator("#seed-spread tbody tr")).to_have_count(len(VARIANTS))
        expect(page.get_by_role("button", name="Cancel the experiment")).to_have_count(0)
        _shoot(page, shot_dir, "experiment-live")


def test_seed_picker_shows_that_seeds_results(webapp_service, two_seeds, shot_dir):  # noqa: F811
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    exp = two_seeds["experiment"]
    eid = exp["id"]
    by_seed = {seed: {c["variant"]: c["job_id"] for c in exp["cells"] if c["seed"] == seed}
               for seed in (0, 1)}
    s.wait_status(by_seed[1][VARIANTS[-1]], timeout=300)
    with chromium_page() as (_, page):
        _sign_in(page, s.base_url)
        page.goto(f"{s.base_url}/app/experiments/{eid}")
        page.wait_for_selector("body[data-gallery-ready='1']")
        picker = page.get_by_label("Seed", exact=True)
        expect(picker).to_have_value("0")
        expect(picker.locator("option")).to_have_text(["Seed 0", "Seed 1"])

        def shown() -> dict[str, str]:
            return {f.get_attribute("data-variant"): f.get_attribute("data-job")
                    for f in page.locator("#gallery-tiles figure.view[data-job]").all()}

        assert shown() == by_seed[0]
        page.wait_for_selector("body[data-losses-ready='1']")
        before = page.locator("#view-v1 canvas").screenshot()
        picker.select_option("1")
        page.wait_for_selector("body[data-gallery-seed='1'][data-gallery-ready='1']")
        page.wait_for_selector("body[data-losses-ready='1']")
        assert shown() == by_seed[1]
        assert page.url.endswith("?seed=1"), page.url
        expect(page.locator("#gallery-caption")).to_contain_text("seed 1")
        for variant in VARIANTS:
            fig = page.locator(f"#gallery-tiles figure.view[data-variant='{variant}']")
            expect(fig.locator("figcaption a")).to_have_attribute(
                "href", f"/app/jobs/{by_seed[1][variant]}")
            expect(fig.locator("svg.loss-chart")).to_have_count(1)
        # a different seed styled the room differently
        assert page.locator("#view-v1 canvas").screenshot() != before
        # the address keeps the choice
        page.reload()
        page.wait_for_selector("body[data-gallery-ready='1']")
        expect(page.get_by_label("Seed", exact=True)).to_have_value("1")
        assert shown() == by_seed[1]

        # each variant's spread over the two seeds, beside Table 2, to fixed decimals
        spread = page.locator("#seed-spread")
        expect(spread.locator("thead th")).to_have_text(
            ["Variant", "Seeds", "Seed 0", "Seed 1", "Mean ± sd", "Range"])
        rows = spread.locator("tbody tr")
        expect(rows).to_have_count(len(VARIANTS))
        for row in rows.all():
            cells = row.locator("td").all_inner_texts()
            assert cells[0] == "2", cells
            assert all(re.fullmatch(r"-?\d\.\d{4}", c) for c in cells[1:3]), cells
            assert re.fullmatch(r"-?\d\.\d{4} ± \d\.\d{4}", cells[3]), cells
            mean = (float(cells[1]) + float(cells[2])) / 2
            assert abs(float(cells[3].split(" ± ")[0]) - mean) <= 1e-4, cells
        for row in page.locator("#table2 tbody tr").all():
            cells = row.locator("td").all_inner_texts()
            assert re.fullmatch(r"\d\.\d{4}", cells[5]) and re.fullmatch(r"\d\.\d{4}", cells[6]), cells
            assert re.fullmatch(r"\d+\.\d{2}", cells[7]), cells
        _shoot(page, shot_dir, "experiment-seed-1")
