"""An experiment made from the web app alone, in Debian's headless Chromium against the real
service (PostgreSQL, Redis, a Celery worker, a tiny CLIP).

Two small synthetic rooms are uploaded, one with predicted labels. Signed in, the researcher opens
the new-experiment form, sees a prompt per category of the chosen scene and the paper's variants
(mask=predicted offered only on the scene with predicted labels), watches the run-time estimate
follow the form (the whole-room mask=none slower per iteration than the base), is refused a
125-word prompt with CLIP's token limit named, then starts base + two variants. On the
experiment's page: the variants in synced 3D (dragging one view moves the others), Table 2 in the
paper's layout (the CSV's rows, in its order), each variant's loss curve, and the study button, whose study has catch
trials. Once jobs have finished, the estimate is from their measured rates. Pages are
photographed at 1280x800 and 390x844 (no horizontal overflow, no console error).
"""
from __future__ import annotations

import csv
import io

import pytest

from experiment_rooms import OPTIONS, write_rooms
from lasst_server_testlib import TOKEN
from test_study_browser import _drag, _need_browser
from test_webapp_browser import (  # noqa: F401 - shot_dir is a fixture
    SIZES, _shoot, chromium_page, shot_dir,
)

pytestmark = pytest.mark.browser

# 125 words: well over CLIP's 77 tokens, which CLIP would cut
LONG_PROMPT = " ".join((["a", "weathered", "oak", "plank", "floor"] * 25))


def _estimate(page) -> dict[str, float]:
    items = page.locator("#estimate [data-role='variants'] li")
    return {li.get_attribute("data-variant"): float(li.get_attribute("data-seconds"))
            for li in items.all()}


def _wait_estimate(page, before: str | None = None) -> str:
    """The estimate's next answer (its ``data-asked`` counter moves past ``before``)."""
    page.wait_for_function(
        "b => { const e = document.getElementById('estimate'); return e.dataset.asked && "
        "e.dataset.asked !== b; }", arg=before or "")
    return page.locator("#estimate").get_attribute("data-asked")


def test_experiment_from_the_web_app(webapp_service, shot_dir, tmp_path):  # noqa: F811
    _need_browser()
    from playwright.sync_api import expect

    rooms = write_rooms(tmp_path / "rooms")
    with_pred = webapp_service.upload_scene(rooms["a"]["mesh"], rooms["a"]["labels"],
                                            predicted=rooms["a"]["predicted_labels"])
    assert with_pred.status_code == 201, with_pred.text
    plain = webapp_service.upload_scene(rooms["b"]["mesh"], rooms["b"]["labels"])
    assert plain.status_code == 201, plain.text
    plain = plain.json()
    base = webapp_service.base_url
    api = webapp_service.client
    with chromium_page() as (context, page):
        page.goto(f"{base}/app/login?next=/app/experiments")
        page.get_by_label("API token").fill(TOKEN)
        page.get_by_role("button", name="Sign in").click()
        page.wait_for_url(f"{base}/app/experiments")
        page.get_by_role("link", name="New experiment").click()
        page.wait_for_url(f"{base}/app/experiments/new*")

        # --- the scene with predicted labels offers mask=predicted; the other does not -------
        page.get_by_label("Scene", exact=True).select_option(with_pred.json()["id"])
        page.wait_for_url(f"**/app/experiments/new?scene={with_pred.json()['id']}")
        expect(page.get_by_role("checkbox", name="mask=predicted")).to_be_enabled()
        page.get_by_label("Scene", exact=True).select_option(plain["id"])
        page.wait_for_url(f"**/app/experiments/new?scene={plain['id']}")
        form = page.locator("#experiment-form")
        expect(form.get_by_role("checkbox", name="mask=predicted")).to_be_disabled()
        expect(form).to_contain_text("no predicted labels on this scene")
        expect(page.locator("#base-variant")).to_have_text(
            "Base (always run): sampling=lasst, mask=gt, regularization=hsv")
        names = [c["name"] for c in plain["categories"]]
        for name in names:       # one prompt per category present on the scene
            expect(page.get_by_label(f"Prompt for {name}")).to_be_visible()
        expect(form.locator("input[name^='prompt:']")).to_have_count(len(names))
        checked = [form.get_by_role("checkbox", name=v) for v in
                   ("sampling=text2mesh", "mask=none", "regularization=rgb",
                    "regularization=none")]
        for box in checked:
            expect(box).to_be_checked()

        # --- the estimate follows the form: fixed costs once per job, mask=none slower per
        # iteration ------------------------------------------------------------------------
        asked = None
        page.get_by_label("Prompt for floor").fill("wooden floor")
        asked = _wait_estimate(page, asked)
        page.get_by_label("Iterations per category").fill("10")
        asked = _wait_estimate(page, asked)
        ten = _estimate(page)
        assert set(ten) == {"base", "sampling=text2mesh", "mask=none", "regularization=rgb",
                            "regularization=none"}, ten
        page.get_by_label("Iterations per category").fill("20")
        asked = _wait_estimate(page, asked)
        twenty = _estimate(page)
        per_ten = {k: twenty[k] - ten[k] for k in ten}  # what ten more iterations cost
        assert per_ten["mask=none"] > 1.5 * per_ten["base"] > 0, (ten, twenty)
        # loading, the view search and export do not grow with the iterations
        assert ten["base"] < twenty["base"] < 2 * ten["base"], (ten, twenty)
        basis = page.locator("#estimate [data-variant='base']").get_attribute("title")
        assert "per job" in basis and "iterations" in basis, basis
        form.get_by_role("checkbox", name="regularization=none").uncheck()
        asked = _wait_estimate(page, asked)
        assert "regularization=none" not in _estimate(page)
        _shoot(page, shot_dir, "experiment-form")

        # --- a 125-word prompt: one sentence naming CLIP's limit, nothing created -------------
        before = api.get("/experiments").json()["total"]
        page.get_by_label("Experiment name").fill("from the form")
        page.get_by_label("Prompt for floor").fill(LONG_PROMPT)
        page.get_by_role("button", name="Start the experiment").click()
        error = page.locator("#form-error")
        expect(error).to_be_visible()
        text = error.inner_text()
        assert "77" in text and "token" in text, text
        assert text.count(". ") == 0, f"more than one sentence: {text}"
        assert api.get("/experiments").json()["total"] == before
        expect(page.get_by_label("Prompt for floor")).to_have_value(LONG_PROMPT)  # kept

        # --- the real one: base + mask=none + regularization=rgb, one seed, one iteration -----
        page.get_by_label("Prompt for floor").fill("wooden floor")
        for v in ("sampling=text2mesh", "regularization=none"):
            form.get_by_role("checkbox", name=v).uncheck()
        for v in ("mask=none", "regularization=rgb"):
            form.get_by_role("checkbox", name=v).check()
        page.get_by_label("Seeds").fill("0")
        page.get_by_label("Iterations per category").fill("3")
        page.get_by_label("Other settings", exact=False).fill(
            "\n".join(f"{k} = {str(v).lower() if isinstance(v, bool) else v}"
                      for k, v in OPTIONS.items()))
        page.get_by_role("button", name="Start the experiment").click()
        page.wait_for_url(f"{base}/app/experiments/*")
        eid = page.url.rsplit("/", 1)[1]
        made = api.get(f"/experiments/{eid}").json()
        # the same experiment POST /experiments makes: its stored request, the paper's base
        assert made["spec"]["name"] == "from the form"
        assert list(made["spec"]["variants"]) == ["base", "mask=none", "regularization=rgb"]
        assert made["spec"]["variants"]["base"] == {"sampling": "lasst", "mask": "gt",
                                                    "regularization": "hsv"}
        assert made["spec"]["runs"] == [{"scene_id": plain["id"],
                                         "prompts": {"floor": "wooden floor"}}]
        assert made["spec"]["iterations"] == 3 and made["spec"]["seeds"] == [0]
        assert made["spec"]["options"]["image_size"] == OPTIONS["image_size"]
        assert made["jobs"] == 3

        # --- its page: the cells finish, then the gallery, Table 2 --------------------------
        for c in made["cells"]:
            expect(page.locator(f"#matrix a[data-job='{c['job_id']}'] [data-role='status']")
                   ).to_have_text("Done", timeout=300_000)
        page.wait_for_selector("body[data-gallery-ready='1']", timeout=60_000)
        tiles = page.locator("#gallery figure.view")
        expect(tiles).to_have_count(4)
        expect(tiles.locator("figcaption")).to_have_text(
            ["Original", "base", "mask=none", "regularization=rgb"])
        expect(page.locator("p.skipped")).to_have_count(0)     # nothing skipped, nothing said
        # --- each variant's loss curve (drawn before the drag: the page settles first) ------
        page.wait_for_selector("body[data-losses-ready='1']")
        for i, variant in enumerate(("base", "mask=none", "regularization=rgb"), 1):
            chart = tiles.nth(i).locator("svg.loss-chart")
            expect(chart).to_have_attribute("aria-label", f"Loss per iteration of {variant}")
            line = chart.locator("polyline[data-term='semantic']")
            expect(line).to_have_count(1)
            assert len(line.get_attribute("points").split()) == 3, line.get_attribute("points")

        canvases = [tiles.nth(i).locator("canvas") for i in range(4)]
        shots = [c.screenshot() for c in canvases]
        assert len(set(shots)) == 4, "two views drew the same picture"
        canvases[0].scroll_into_view_if_needed()   # the mouse drags what is on the screen
        _drag(page, "#view-original canvas", 120, 25)
        page.wait_for_timeout(200)
        moved = [c.screenshot() != before_png for c, before_png in zip(canvases, shots)]
        assert all(moved), f"views that moved with the drag: {moved}"
        page.get_by_role("button", name="Reset view").click()

        head = page.locator("#table2 thead th").all_inner_texts()
        assert head[:3] == ["Regularization", "Sampling", "Mask"], head
        shown = [tuple(r.locator("td").all_inner_texts()[:4])
                 for r in page.locator("#table2 tbody tr").all()]
        with page.expect_download() as dl:
            page.get_by_role("link", name="Table 2 (CSV)").click()
        words = {"hsv": "HSV", "rgb": "RGB", "none": "None", "lasst": "LASST", "gt": "GT",
                 "scannet": "ScanNet"}
        rows = list(csv.DictReader(io.StringIO(open(dl.value.path()).read())))
        # one dataset: the page leaves out the CSV's "all" rows, which repeat it
        assert {r["dataset"] for r in rows} == {"scannet", "all"}
        rows = [r for r in rows if r["dataset"] != "all"]
        assert shown == [tuple(words.get(r[k], r[k]) for k in
                               ("regularization", "sampling", "mask", "dataset")) for r in rows]
        # the paper's layout: regulariser rows (rgb before hsv) on the gt mask, then mask=none
        assert [r[:3] for r in shown] == [("RGB", "LASST", "GT"), ("HSV", "LASST", "GT"),
                                          ("HSV", "LASST", "None")], shown
        _shoot(page, shot_dir, "experiment-gallery")

        # --- the study button: a study with catch trials --------------------------------------
        page.get_by_role("button", name="Create the study").click()
        page.wait_for_url(f"{base}/app/studies/*")
        sid = page.url.rsplit("/", 1)[1]
        study = api.get(f"/studies/{sid}").json()
        assert study["catch_trials"] >= 1, study
        assert api.get(f"/experiments/{eid}").json()["study_id"] == sid

        # --- once jobs have finished, the estimate is measured (and near what they took) ------
        page.goto(f"{base}/app/experiments/new?scene={plain['id']}")
        page.get_by_label("Prompt for floor").fill("wooden floor")
        page.get_by_label("Iterations per category").fill("1")
        _wait_estimate(page)
        items = page.locator("#estimate [data-role='variants'] li")
        assert all("measured" in t for t in items.all_inner_texts()), items.all_inner_texts()

        # --- an experiment that skips mask=predicted says so in one plain line ---------------
        r = api.post("/experiments", json={
            "name": "paper matrix", "runs": [{"scene_id": plain["id"],
                                              "prompts": {"floor": "a tiled floor"}}],
            "iterations": 1, "options": dict(OPTIONS)})
        assert r.status_code == 202, r.text
        page.goto(f"{base}/app/experiments/{r.json()['id']}")
        skipped = page.locator("p.skipped")
        expect(skipped).to_have_count(1)
        expect(skipped).to_have_text(
            f"mask=predicted skipped: scene '{plain['name']}' has no predicted labels")
        expect(page.locator("#content, main").first).not_to_contain_text("Skipped: 0")
        api.post(f"/experiments/{r.json()['id']}/cancel")
    for name in ("experiment-form", "experiment-gallery"):
        for size in SIZES:
            assert (shot_dir / f"{name}-{size}.png").stat().st_size > 10_000
