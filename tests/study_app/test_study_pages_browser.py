"""Every study page and the web app's study admin page in headless Chromium at 1280x800 (mouse)
and 390x844 (a phone: touch, mobile viewport), photographed full-page into the test's folder:
the photographs are as wide as the screen and the page never scrolls sideways
(``scrollWidth <= innerWidth``), the 3D views drew the room, the hints name the device's
gestures, the description reads in sentences, the practice trial comes once and is not counted,
every legend entry of a 15-category scene is on the page (not clipped inside a box), and no page
logs an error.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import re
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from study_fixtures import TOKEN
from test_study_browser import (CHROMIUM, CHROMIUM_ARGS, _drawn_fraction, _need_browser,
                                server)  # noqa: F401  (the uvicorn fixture)

pytestmark = pytest.mark.browser

AUTH = {"Authorization": f"Bearer {TOKEN}"}
DEVICES = {
    "desktop": {"viewport": {"width": 1280, "height": 800}},
    "phone": {"viewport": {"width": 390, "height": 844}, "has_touch": True, "is_mobile": True},
}
SENTENCES = re.compile(r"^(Make the [a-z ]+ look like: [^;]+?\.)( Make the [a-z ]+ look like: [^;]+?\.)*$")


class Pages:
    """One Chromium context of ``device``; every console error, page error and refused request
    is kept for the final check."""

    def __init__(self, browser, device: str, shots: Path):
        self.device, self.shots = device, shots
        self.size = DEVICES[device]["viewport"]
        self.context = browser.new_context(device_scale_factor=1, **DEVICES[device])
        self.page = self.context.new_page()
        self.page.set_default_timeout(60_000)
        self.problems: list[str] = []
        self.page.on("console", lambda m: self.problems.append(m.text)
                     if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.problems.append(str(e)))
        self.page.on("response", lambda r: self.problems.append(f"{r.status} {r.url}")
                     if r.status >= 400 else None)

    def look(self, name: str) -> Path:
        """A full-page photograph: as wide as the screen, nothing to scroll sideways."""
        page = self.page
        path = self.shots / f"{name}-{self.device}.png"
        page.screenshot(path=str(path), full_page=True)
        with Image.open(path) as im:
            width, height = im.size
        assert width == self.size["width"], f"{name} on {self.device}: photo {width}px wide"
        assert height >= self.size["height"] - 1
        wide = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        assert wide <= 0, f"{name} on {self.device}: {wide}px wider than the screen"
        return path


def _views_drawn(page, name: str) -> None:
    for key in ("original", "left", "right"):
        frac = _drawn_fraction(page.locator(f"#view-{key} canvas").screenshot())
        assert frac > 0.05, f"{name}: viewport {key} drew {frac:.1%} of the room"


def _hints(page, device: str) -> None:
    hints = page.locator("[data-hints]").all_inner_texts()
    assert hints
    for text in hints:
        if device == "phone":
            assert "pinch to zoom" in text and "two-finger drag to pan" in text, text
            assert "scroll" not in text and "right-drag" not in text, text
        else:
            assert "scroll to zoom" in text and "right-drag to pan" in text, text


def _plain(page) -> str:
    text = page.locator("#prompt").inner_text().strip()
    assert SENTENCES.match(text), f"the description is not in sentences: {text!r}"
    return text


def _study_world(world) -> None:
    sc = world.scene("scannet", seed=0)
    for p in ({"floor": "wooden floor", "refrigerator": "steel refrigerator"},
              {"wall": "red brick wall"}, {"sofa": "a green velvet sofa"},
              {"floor": "marble floor", "wall": "blue wall"}):
        world.job(sc, p, sampling="lasst")
        world.job(sc, p, sampling="text2mesh")


@pytest.mark.parametrize("device", list(DEVICES))
def test_study_pages_at_both_sizes(world, server, tmp_path, device):  # noqa: F811
    _need_browser()
    from playwright.sync_api import expect, sync_playwright

    _study_world(world)
    r = httpx.post(f"{server}/studies", headers=AUTH, timeout=60, json={
        "name": "Pages", "group_size": 2, "groups_per_participant": 2,
        "comparisons": [{"name": "Sampling", "setting_a": {"sampling": "lasst"},
                         "setting_b": {"sampling": "text2mesh"}}]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            s = Pages(browser, device, tmp_path)
            page = s.page
            page.goto(f"{server}/study/{sid}")
            expect(page.get_by_role("button", name="I agree")).to_be_visible()
            s.look("consent")
            page.get_by_role("button", name="I agree").click()
            # The instructions and the practice trial.
            page.wait_for_url(f"{server}/study/{sid}/instructions")
            expect(page.get_by_role("heading", name="How it works")).to_be_visible()
            page.wait_for_selector("body[data-ready='1']")
            _hints(page, device)
            _plain(page)
            _views_drawn(page, "practice")
            s.look("instructions")
            page.get_by_role("button", name="Room B").click()
            start = page.get_by_role("link", name="Start the study")
            expect(start).to_be_visible()
            expect(page.locator("#status")).to_contain_text("not counted")
            s.look("practice-answered")
            with page.expect_navigation():
                start.click()
            # Two groups of two trials with a break between them, then the end.
            for group in (1, 2):
                for i in (1, 2):
                    page.wait_for_selector("body[data-ready='1']")
                    assert page.locator("#progress-text").inner_text().startswith(f"Trial {i} of 2")
                    _hints(page, device)
                    _plain(page)
                    if i == 1:
                        _views_drawn(page, f"trial {group}.{i}")
                        s.look(f"trial-{group}")
                    with page.expect_navigation():
                        page.get_by_role("button", name="Room A").click()
                if group == 1:
                    expect(page.get_by_role("heading", name="Group 1 of 2 done")).to_be_visible()
                    s.look("break")
                    with page.expect_navigation():
                        page.get_by_role("button", name="Continue with the next group").click()
            expect(page.locator("#completion-code")).to_be_visible()
            s.look("end")
            # The practice came once: the instructions now lead on, to the end.
            page.goto(f"{server}/study/{sid}/instructions")
            expect(page.locator("#completion-code")).to_be_visible()
        finally:
            browser.close()
    assert not s.problems, s.problems
    rows = list(csv.DictReader(io.StringIO(
        httpx.get(f"{server}/studies/{sid}/choices.csv", headers=AUTH).text)))
    assert len(rows) == 4 and {r["chosen_side"] for r in rows} == {"left"}
    assert sum(p["judged"] for p in httpx.get(f"{server}/studies/{sid}",
                                              headers=AUTH).json()["pairs"]) == 4


def _many_category_room(tmp_path: Path) -> tuple[Path, Path, int]:
    """A synthetic ScanNet-layout room whose walls and floor are cut into more categories: 15
    in all, bag among them with a few dozen vertices."""
    from lasst.testing.synthetic import make_room, write_scannet_pair

    room = make_room(seed=3, target_vertices=3000)
    labels = room.labels.copy()
    walls = np.flatnonzero(labels == 1)
    for new, chunk in zip((8, 9, 30, 16, 13),
                          np.array_split(walls[np.argsort(room.vertices[walls, 0])], 6)[1:]):
        labels[chunk] = new
    floor = np.flatnonzero(labels == 2)
    labels[floor[: len(floor) // 4]] = 20
    labels[floor[-40:]] = 37
    room = dataclasses.replace(room, labels=labels)
    mesh, labels_path = write_scannet_pair(room, tmp_path, "scene0999_00")
    return mesh, labels_path, len(set(labels.tolist()) - {0})


LEGEND_METRICS = """() => Array.from(document.querySelectorAll('#legend .legend-item')).map((el) => {
  // A box that clips (overflow other than visible) must hold all it contains: an inner
  // scroll hides entries whatever the page's own scroll position.
  let clippedBy = null;
  const r0 = el.getBoundingClientRect();
  for (let a = el.parentElement; a && a !== document.body; a = a.parentElement) {
    const s = getComputedStyle(a);
    if (s.overflowX === 'visible' && s.overflowY === 'visible') continue;
    const b = a.getBoundingClientRect();
    const outside = r0.top < b.top - 0.5 || r0.bottom > b.bottom + 0.5 || r0.left < b.left - 0.5
      || r0.right > b.right + 0.5;
    if (outside || a.scrollHeight > a.clientHeight + 1 || a.scrollWidth > a.clientWidth + 1) {
      clippedBy = `${a.tagName}.${a.className || a.id}`;
    }
  }
  el.scrollIntoView({block: 'center'});
  const r = el.getBoundingClientRect();
  const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
  return {name: el.querySelector('.legend-name').textContent.trim(), width: r.width,
          height: r.height, clippedBy, onScreen: r.top >= 0 && r.bottom <= innerHeight
          && r.left >= 0 && r.right <= innerWidth, hit: Boolean(hit && el.contains(hit))};
})"""


def _sign_in(page, server: str, next_path: str) -> None:
    from playwright.sync_api import expect

    page.goto(f"{server}{next_path}")
    page.get_by_label("API token").fill("not-the-token")
    page.get_by_role("button", name="Sign in").click()
    alert = page.get_by_role("alert")
    expect(alert).to_contain_text("That is not this server's API token")
    assert "`" not in alert.inner_text(), alert.inner_text()
    page.get_by_label("API token").fill(TOKEN)
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_url(f"{server}{next_path}")


@pytest.mark.parametrize("device", list(DEVICES))
def test_study_admin_page_and_legend_at_both_sizes(world, server, tmp_path, device):  # noqa: F811
    _need_browser()
    from playwright.sync_api import expect, sync_playwright

    _study_world(world)
    r = httpx.post(f"{server}/studies", headers=AUTH, timeout=60, json={
        "name": "Admin page", "group_size": 2, "groups_per_participant": 2,
        "comparisons": [{"name": "Sampling", "setting_a": {"sampling": "lasst"},
                         "setting_b": {"sampling": "text2mesh"}}]})
    sid = r.json()["id"]
    mesh, labels, n_categories = _many_category_room(tmp_path)
    up = httpx.post(f"{server}/scenes", headers=AUTH, timeout=120, data={"dataset": "scannet"},
                    files={"mesh": (mesh.name, mesh.read_bytes()),
                           "labels": (labels.name, labels.read_bytes())})
    assert up.status_code == 201, up.text
    assert len(up.json()["categories"]) == n_categories == 15
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            s = Pages(browser, device, tmp_path)
            page = s.page
            _sign_in(page, server, f"/app/studies/{sid}")
            s.problems = [x for x in s.problems if not x.startswith("401 ")
                          and "Failed to load resource" not in x]  # the wrong token, refused
            expect(page.get_by_role("heading", name="Settings")).to_be_visible()
            s.look("study-admin")
            page.get_by_label("Trials per group", exact=True).fill("1")
            page.get_by_label("Catch trials per group").fill("1")
            page.get_by_label(re.compile("Completion link")).fill("https://example.org/c/{code}")
            page.get_by_role("button", name="Save the settings").click()
            expect(page.locator("#design-saved")).to_have_text("Saved.")
            s.look("study-admin-saved")
            got = httpx.get(f"{server}/studies/{sid}", headers=AUTH).json()
            assert (got["group_size"], got["catch_trials"], got["completion_url"]) == \
                (1, 1, "https://example.org/c/{code}")
            # The scene page's legend: every entry on the page, none clipped inside a box.
            page.goto(f"{server}/app/scenes/{up.json()['id']}")
            page.wait_for_selector("#legend .legend-item")
            page.wait_for_timeout(500)
            s.look("scene-legend")
            entries = page.evaluate(LEGEND_METRICS)
            assert len(entries) == 15, entries
            for e in entries:
                assert e["width"] > 0 and e["height"] > 0, e
                assert e["clippedBy"] is None, f"{e['name']} is clipped by {e['clippedBy']}"
                assert e["onScreen"] and e["hit"], e
        finally:
            browser.close()
    assert not s.problems, s.problems
