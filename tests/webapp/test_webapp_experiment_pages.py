"""The experiment and study pages, in Debian's headless Chromium against the real service.

A tiny experiment (one room, base + one variant, one seed, one iteration, tiny CLIP) is made
through the JSON API; signed in, the researcher watches its grid cells reach done, reads Table 2
and its picture, creates the study with the page's button, and sees the study page's counts and
Table 1 change as a participant answers. Signed out, the pages redirect to the sign-in and their
form posts are refused without the CSRF token. Every page is photographed at 1280x800 and
390x844 (into ``LASST_WEBAPP_SCREENSHOT_DIR`` when set, else a temporary folder).
"""
from __future__ import annotations

import csv
import io
import time

import httpx
import pytest

from experiment_rooms import OPTIONS, write_rooms
from lasst_server_testlib import TOKEN
from test_experiments_serve import _answer
from test_study_browser import _need_browser
from test_webapp_browser import (  # noqa: F401 - shot_dir is a fixture
    SIZES, _shoot, chromium_page, shot_dir,
)

pytestmark = pytest.mark.browser


def _experiment(service, tmp_path) -> dict:
    rooms = write_rooms(tmp_path / "rooms")
    room = rooms["a"]
    r = service.upload_scene(room["mesh"], room["labels"], dataset="scannet")
    assert r.status_code == 201, r.text
    body = {"name": "tiny matrix", "runs": [{"scene_id": r.json()["id"],
                                             "prompts": {"floor": "wooden floor"}}],
            "variants": {"base": {}, "rgb": {"regularization": "rgb"}}, "seeds": [0],
            "iterations": 1, "options": dict(OPTIONS)}
    r = service.client.post("/experiments", json=body)
    assert r.status_code == 202, r.text
    return r.json()


def _natural_width(page, selector: str) -> int:
    deadline = time.monotonic() + 30
    while True:
        w = page.evaluate(f"document.querySelector({selector!r}).naturalWidth")
        if w or time.monotonic() > deadline:
            return w
        page.wait_for_timeout(200)


def test_experiment_and_study_pages(webapp_service, shot_dir, tmp_path):  # noqa: F811
    _need_browser()
    from playwright.sync_api import expect

    exp = _experiment(webapp_service, tmp_path)
    eid = exp["id"]
    base = webapp_service.base_url
    with chromium_page() as (context, page):
        # --- sign in, straight into the experiments list ---------------------------------
        page.goto(f"{base}/app/experiments")
        assert page.url.startswith(f"{base}/app/login")
        page.get_by_label("API token").fill(TOKEN)
        page.get_by_role("button", name="Sign in").click()
        page.wait_for_url(f"{base}/app/experiments")
        expect(page.get_by_role("heading", name="Experiments", exact=True)).to_be_visible()
        row = page.locator(f"#experiment-list tr[data-experiment='{eid}']")
        expect(row).to_contain_text("tiny matrix")
        expect(row.locator("td").nth(1)).to_have_text("2")
        expect(page.get_by_role("link", name="Experiments", exact=True)).to_have_attribute(
            "aria-current", "page")
        _shoot(page, shot_dir, "experiments")

        # --- the experiment: its grid cells reach done without a reload -------------------
        row.get_by_role("link", name="tiny matrix").click()
        page.wait_for_url(f"{base}/app/experiments/{eid}")
        expect(page.get_by_role("heading", name="tiny matrix")).to_be_visible()
        grid = page.locator("#matrix")
        expect(grid.locator("thead th")).to_have_text(["Run", "base", "rgb"])
        cells = grid.locator("a.cell")
        expect(cells).to_have_count(2)
        for c in exp["cells"]:
            link = grid.locator(f"a[data-job='{c['job_id']}']")
            expect(link).to_have_attribute("href", f"/app/jobs/{c['job_id']}")
        # (whether a job has finished by now depends on the worker the suite already runs, so
        # the empty-table notice is not asserted; Table 2 is, once the cells are done)
        for c in exp["cells"]:
            expect(grid.locator(f"a[data-job='{c['job_id']}'] [data-role='status']")
                   ).to_have_text("Done", timeout=300_000)
        expect(page.locator("#experiment-status [data-role='status']")).to_have_text("Done")
        # Table 2 and its picture filled in as the jobs finished
        table2 = page.locator("#table2 tbody tr")
        # one dataset: each variant's ScanNet row, no duplicate "all" row
        expect(table2).to_have_count(2, timeout=30_000)
        # the paper's layout: regulariser, sampling, mask, dataset, runs, score, sd, time, variant
        shown = {(t[-1], t[3], t[4]) for t in (r.locator("td").all_inner_texts()
                                               for r in table2.all())}
        assert shown == {(v, "ScanNet", "1") for v in ("base", "rgb")}, shown
        for r in table2.all():
            score = r.locator("td").nth(5).inner_text()
            assert 0 < float(score) <= 1, score
        expect(page.locator("#variant-progress tr[data-variant='rgb'] [data-role='caption']")
               ).to_have_text("1 of 1 iterations")
        expect(page.locator("#failures")).to_have_text("No job has failed.")
        img = page.get_by_alt_text("Table 2: CLIP score per variant and dataset")
        expect(img).to_be_visible()
        # (its address names how many jobs it was drawn from, so a new result fetches it anew)
        assert img.get_attribute("src").split("?")[0] == f"/experiments/{eid}/table2.png"
        assert _natural_width(page, "img.figure") > 0, "Table 2's picture was not drawn"
        with page.expect_download() as dl:
            page.get_by_role("link", name="Table 2 (CSV)").click()
        rows = list(csv.DictReader(io.StringIO(open(dl.value.path()).read())))
        assert sorted((r["variant"], r["dataset"]) for r in rows) == [
            ("base", "all"), ("base", "scannet"), ("rgb", "all"), ("rgb", "scannet")]
        with page.expect_download() as dl:
            page.get_by_role("link", name="Every run (CSV)").click()
        assert len(list(csv.DictReader(io.StringIO(open(dl.value.path()).read())))) == 2
        expect(page.get_by_role("button", name="Cancel the experiment")).to_have_count(0)
        _shoot(page, shot_dir, "experiment")

        # --- the study, made with the button (keyboard) -----------------------------------
        button = page.get_by_role("button", name="Create the study")
        button.focus()
        page.keyboard.press("Enter")
        page.wait_for_url(f"{base}/app/studies/*")
        sid = page.url.rsplit("/", 1)[1]
        api = webapp_service.client.get(f"/experiments/{eid}").json()
        assert api["study_id"] == sid
        expect(page.get_by_role("heading", name="tiny matrix")).to_be_visible()
        counts = page.locator("#study-counts")
        expect(counts.locator("[data-role='started']")).to_have_text("0")
        expect(counts.locator("[data-role='choices']")).to_have_text("0")
        link = page.get_by_label("Participant link")
        assert link.input_value() == f"{base}/study/{sid}"
        pairs = page.locator("#pairs tbody tr")
        expect(pairs).to_have_count(1)
        expect(pairs.first).to_contain_text("base vs rgb")
        expect(pairs.first.locator("[data-role='judged']")).to_have_text("0")
        t1 = page.locator("#table1 tbody tr")
        expect(t1.first.locator("td").nth(0)).to_have_text("base vs rgb")
        expect(t1.first.locator("td").nth(2)).to_have_text("0")
        picture_before = page.locator("#table1-picture").get_attribute("src")
        _shoot(page, shot_dir, "study")

        # --- participants answer: the page's counts and Table 1 follow, without a reload ---
        page.evaluate("window.__sameDocument = 'yes'")
        # the button's study has catch trials: each participant sees the pair and every catch
        catch = webapp_service.client.get(f"/studies/{sid}").json()["catch_trials"]
        assert api["study_id"] and catch >= 1
        assert _answer(base, sid, "left") == 1 + catch
        assert _answer(base, sid, "left") == 1 + catch
        expect(counts.locator("[data-role='started']")).to_have_text("2", timeout=30_000)
        expect(counts.locator("[data-role='finished']")).to_have_text("2")
        expect(counts.locator("[data-role='choices']")).to_have_text(str(2 * (1 + catch)))
        expect(pairs.first.locator("[data-role='judged']")).to_have_text("2")
        # Table 1 leaves out a participant who failed the catch trial (answering "left" on
        # every trial fails it when the stylised room is on the right): the API's count
        res = webapp_service.client.get(f"/studies/{sid}/results").json()
        n_all = res["table"][0]["cells"]["all"]["n"]
        all_row = page.locator("#table1 tbody tr", has_text="all")
        expect(all_row.locator("td").nth(2)).to_have_text(str(n_all))
        assert page.evaluate("window.__sameDocument") == "yes", "the page was reloaded"
        if n_all:
            expect(page.locator("#table1-picture")).not_to_have_attribute("src", picture_before)
        assert _natural_width(page, "#table1-picture") > 0, "Table 1's picture was not drawn"
        for label, name in (("Table 1 (results.csv)", "results.csv"),
                            ("Every choice (choices.csv)", "choices.csv"),
                            ("Participants (participants.csv)", "participants.csv")):
            with page.expect_download() as dl:
                page.get_by_role("link", name=label).click()
            assert dl.value.suggested_filename == f"study-{sid}-{name}"
            lines = list(csv.DictReader(io.StringIO(open(dl.value.path()).read())))
            assert len(lines) == {"results.csv": 1, "choices.csv": 2 * (1 + catch),
                                  "participants.csv": 2}[name]
        _shoot(page, shot_dir, "study-answered")

        # --- the studies list --------------------------------------------------------------
        page.get_by_role("link", name="Studies", exact=True).click()
        listed = page.locator("#study-list tbody tr", has_text="tiny matrix")
        expect(listed.locator("td")).to_have_text(["tiny matrix", "open", "1", "2", "2",
                                                   str(2 * (1 + catch))])
        _shoot(page, shot_dir, "studies")

        # --- with the session but without the CSRF token: refused ----------------------------
        cookie = {c["name"]: c["value"] for c in context.cookies()}["lasst_app_session"]
        with httpx.Client(base_url=base, cookies={"lasst_app_session": cookie}) as signed:
            for path in (f"/app/experiments/{eid}/study", f"/app/experiments/{eid}/cancel"):
                r = signed.post(path, data={})
                assert r.status_code == 403 and "security token" in r.text, (path, r.text)
                r = signed.post(path, data={"csrf_token": "forged"})
                assert r.status_code == 403, path
            assert signed.get(f"/app/studies/{sid}").status_code == 200

    # --- signed out: the pages send to the sign-in, the posts are refused ------------------------
    with httpx.Client(base_url=base) as anon:
        for path in ("/app/experiments", f"/app/experiments/{eid}", "/app/studies",
                     f"/app/studies/{sid}"):
            r = anon.get(path)
            assert r.status_code == 303 and r.headers["location"].startswith("/app/login?next="), path
        for path in (f"/app/experiments/{eid}/status.json", f"/app/studies/{sid}/status.json",
                     f"/experiments/{eid}/table2.png", f"/studies/{sid}/results.png"):
            assert anon.get(path).status_code == 401, path
        for path in (f"/app/experiments/{eid}/study", f"/app/experiments/{eid}/cancel"):
            assert anon.post(path, data={}).status_code == 403, path
    for name in ("experiments", "experiment", "study", "study-answered", "studies"):
        for size in SIZES:
            assert (shot_dir / f"{name}-{size}.png").stat().st_size > 10_000
