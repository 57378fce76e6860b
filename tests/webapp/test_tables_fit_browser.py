"""Every table of the jobs list, the experiments list and an experiment's page fits a 1280 px
and a 390 px wide window, in Chromium against the real service: no cell's content spills out of
its cell, a table wider than its box scrolls inside it (never the page), and the jobs list's
Cancel buttons are on screen without scrolling sideways (at 1280 px the jobs list needs no
scrolling at all)."""
from __future__ import annotations

import pytest

from experiment_rooms import OPTIONS, write_rooms
from test_job_page_browser import _sign_in
from test_study_browser import _need_browser
from test_webapp_browser import SIZES, chromium_page

pytestmark = pytest.mark.browser

# Long prompts and many variants: the widest rows the pages show.
# (mask=none joins them into one text, which must stay within CLIP's 77 tokens)
PROMPTS = {"floor": "a weathered oak plank floor with dark knots and a soft sheen",
           "wall": "a pale green wall of hand-made ceramic tiles"}
VARIANTS = {"base": {}, "regularization=rgb": {"regularization": "rgb"},
            "regularization=none": {"regularization": "none"},
            "sampling=text2mesh": {"sampling": "text2mesh"}, "mask=none": {"mask": "none"}}

FIT = """() => {
  const out = [];
  const name = (el) => el.id || el.className || el.tagName;
  for (const t of document.querySelectorAll('main table')) {
    const wrap = t.closest('.table-wrap') || t.parentElement;
    const box = wrap.getBoundingClientRect();
    const scrolls = ['auto', 'scroll'].includes(getComputedStyle(wrap).overflowX);
    if (box.left < -1 || box.right > window.innerWidth + 1) {
      out.push(`${name(t)}: its box runs off the window (${box.left}..${box.right})`);
    }
    if (t.scrollWidth > wrap.clientWidth + 1 && !scrolls) {
      out.push(`${name(t)}: ${t.scrollWidth}px wide in a ${wrap.clientWidth}px box that does not scroll`);
    }
    for (const c of t.querySelectorAll('th, td')) {
      if (c.offsetParent === null) continue;
      if (c.scrollWidth > c.clientWidth + 1) {
        out.push(`${name(t)}: a cell's content is ${c.scrollWidth}px in ${c.clientWidth}px: ${c.textContent.trim().slice(0, 40)}`);
      }
    }
  }
  return out;
}"""

CANCELS = """() => [...document.querySelectorAll('#job-list form[data-role="cancel"]:not([hidden]) button')]
  .map((b) => { const r = b.getBoundingClientRect(); const w = b.closest('.table-wrap');
                return { left: r.left, right: r.right, width: r.width, wrapLeft: w.scrollLeft,
                         wrap: w.getBoundingClientRect().right }; })"""


def test_tables_fit_1280_and_390_px(webapp_service, tmp_path):
    _need_browser()
    s = webapp_service
    room = write_rooms(tmp_path / "rooms")["a"]
    r = s.upload_scene(room["mesh"], room["labels"], dataset="scannet")
    assert r.status_code in (200, 201), r.text
    scene = r.json()["id"]
    prompts = {k: v for k, v in PROMPTS.items() if k in {c["name"] for c in r.json()["categories"]}}
    prompts = prompts or {"floor": PROMPTS["floor"]}
    # a long job holds the one worker, so the experiment's jobs wait with their Cancel buttons
    blocker = s.post_job(scene, {k: "a long run" for k in prompts}, iterations=5000)
    assert blocker.status_code == 202, blocker.text
    exp = s.client.post("/experiments", json={
        "name": "a matrix with long prompts and every variant of the paper",
        "runs": [{"scene_id": scene, "prompts": prompts}], "variants": VARIANTS,
        "seeds": [0, 1], "iterations": 1, "options": dict(OPTIONS)})
    assert exp.status_code == 202, exp.text
    eid = exp.json()["id"]
    try:
        with chromium_page() as (_, page):
            _sign_in(page, s.base_url)
            for path in ("/app/jobs", "/app/experiments", f"/app/experiments/{eid}"):
                page.goto(f"{s.base_url}{path}")
                for size, (w, h) in SIZES.items():
                    page.set_viewport_size({"width": w, "height": h})
                    page.wait_for_timeout(300)
                    problems = page.evaluate(FIT)
                    assert not problems, f"{path} at {size}: {problems}"
                    overflow = page.evaluate(
                        "document.documentElement.scrollWidth - window.innerWidth")
                    assert overflow <= 1, f"{path} at {size}: the page is {overflow}px too wide"
                    if path != "/app/jobs":
                        continue
                    if size == "desktop":
                        sideways = page.evaluate(
                            "(() => { const t = document.querySelector('#job-list');"
                            " return t.scrollWidth - t.closest('.table-wrap').clientWidth; })()")
                        assert sideways <= 1, f"the jobs list needs {sideways}px of scrolling"
                    cancels = page.evaluate(CANCELS)
                    assert len(cancels) >= len(VARIANTS), cancels
                    for b in cancels:
                        assert b["width"] > 0 and b["left"] >= 0 and b["right"] <= min(w, b["wrap"]) \
                            and b["wrapLeft"] == 0, f"a Cancel button is cut at {size}: {b}"
    finally:
        s.client.post(f"/experiments/{eid}/cancel")
        s.client.post(f"/jobs/{blocker.json()['id']}/cancel")
