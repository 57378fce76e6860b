"""``static/loss_chart.js`` in Chromium: one line per term and category, a legend entry per
term, axes with labels, a gap where a value is missing, a redraw that replaces the chart, and an
empty chart (no iteration yet) that still draws its axes."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from lasst_server_testlib import free_port
from test_study_browser import CHROMIUM, CHROMIUM_ARGS, _need_browser

pytestmark = pytest.mark.browser

STATIC = Path(__file__).resolve().parents[2] / "static"

LOSSES = {"categories": [
    {"name": "floor", "iterations": [1, 2, 3, 4],
     "semantic": [-0.5, -0.6, -0.7, -0.75], "forbidden": [0.2, 0.19, 0.18, 0.18],
     "regularization": [0.0, 0.01, None, 0.02], "total": [-0.3, -0.4, -0.52, -0.55]},
    {"name": "wall", "iterations": [1, 3, 5],
     "semantic": [-0.4, -0.55, -0.65], "forbidden": [0.21, 0.2, 0.2],
     "regularization": [0.0, 0.01, 0.015], "total": [-0.19, -0.34, -0.435]},
]}


@pytest.fixture(scope="module")
def static_server():
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1",
                             "--directory", str(STATIC)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                httpx.get(f"{url}/loss_chart.js", timeout=1).raise_for_status()
                break
            except httpx.HTTPError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_loss_chart_draws_terms_categories_and_legend(static_server):
    _need_browser()
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{static_server}/shared/")  # any page of the origin
            out = page.evaluate("""async (losses) => {
              const { drawLossChart } = await import('/loss_chart.js');
              document.body.innerHTML = '<div id="c" style="width:600px"></div>';
              const c = document.getElementById('c');
              const first = drawLossChart(c, losses);
              const svg = c.querySelector('svg');
              const lines = [...svg.querySelectorAll('polyline')].map((l) => [l.dataset.term, l.getAttribute('points').split(' ').length]);
              const dots = [...svg.querySelectorAll('circle')].map((d) => d.dataset.term);
              const legend = [...svg.querySelectorAll('.legend text')].map((t) => t.textContent);
              const text = [...svg.querySelectorAll('.axes text')].map((t) => t.textContent);
              const width = svg.getBoundingClientRect().width;
              const again = drawLossChart(c, losses, { terms: ['total'], category: 'wall' });
              const after = c.querySelectorAll('svg').length;
              const totalLines = c.querySelectorAll('polyline[data-term="total"]').length;
              const otherLines = c.querySelectorAll('polyline:not([data-term="total"])').length;
              const empty = drawLossChart(c, { categories: [] });
              return { first: first.points, lines, dots, legend, text, width, again: again.points,
                       after, totalLines, otherLines, empty: empty.points,
                       emptyLabel: c.querySelector('svg').getAttribute('aria-label'),
                       role: c.querySelector('svg').getAttribute('role') };
            }""", LOSSES)
        finally:
            browser.close()
    assert not errors, errors
    # 7 points per term, less the one missing regularisation value
    assert out["first"] == {"semantic": 7, "forbidden": 7, "regularization": 6}
    # floor's regularisation is split by the gap into a 2-point line and a lone point
    assert sorted(out["lines"]) == sorted([
        ["semantic", 4], ["semantic", 3], ["forbidden", 4], ["forbidden", 3],
        ["regularization", 2], ["regularization", 3]])
    assert out["dots"] == ["regularization"]
    assert out["legend"] == ["semantic", "forbidden", "regularisation"]
    assert "floor" in out["text"] and "wall" in out["text"] and "iteration" in out["text"]
    assert "0" in out["text"] and not any("e-" in t for t in out["text"]), out["text"]
    assert 0 < out["width"] <= 640
    assert out["again"] == {"total": 3}
    assert out["after"] == 1 and out["totalLines"] == 1 and out["otherLines"] == 0
    assert out["empty"] == {"semantic": 0, "forbidden": 0, "regularization": 0}
    assert "no iteration yet" in out["emptyLabel"] and out["role"] == "img"


def _long_losses(n: int) -> dict:
    its = list(range(1, n + 1))
    return {"categories": [
        {"name": name, "iterations": its, "semantic": [-0.5 - i / (4 * n) for i in its],
         "forbidden": [0.2] * n, "regularization": [0.01] * n, "total": [-0.3] * n}
        for name in ("floor", "wall")]}


def test_loss_chart_fills_its_width_with_ticks_apart_and_follows_a_resize(static_server):
    """Two categories of 300 iterations: the chart is as wide as its container, its iteration
    labels are nice numbers that never touch (no "3001" where the floor's 300 meets the wall's
    1), and a narrower container redraws it narrower, still apart."""
    _need_browser()
    from playwright.sync_api import sync_playwright

    measure = """() => {
      const c = document.getElementById('c');
      const svg = c.querySelector('svg');
      const boxes = [...svg.querySelectorAll('.axes text.tick')].map((t) => {
        const b = t.getBoundingClientRect(); return [t.textContent, b.left, b.right]; });
      const right = svg.getBoundingClientRect().right;
      const legend = [...svg.querySelectorAll('.legend text')].map((t) => t.getBoundingClientRect().right - right);
      return { box: c.clientWidth, svg: svg.getBoundingClientRect().width,
               view: Number(svg.getAttribute('viewBox').split(' ')[2]), ticks: boxes, legend };
    }"""
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"{static_server}/shared/")
            page.evaluate("""async (losses) => {
              const { drawLossChart } = await import('/loss_chart.js');
              document.body.innerHTML = '<div id="c" style="width:1100px"></div>';
              drawLossChart(document.getElementById('c'), losses);
            }""", _long_losses(300))
            wide = page.evaluate(measure)
            page.evaluate("document.getElementById('c').style.width = '420px'")
            page.wait_for_function(
                "() => Number(document.querySelector('#c svg').getAttribute('viewBox').split(' ')[2]) < 500")
            narrow = page.evaluate(measure)
            page.evaluate("document.getElementById('c').style.width = '250px'")
            page.wait_for_function(
                "() => Number(document.querySelector('#c svg').getAttribute('viewBox').split(' ')[2]) < 300")
            phone = page.evaluate(measure)
        finally:
            browser.close()
    for shown in (wide, narrow, phone):
        assert abs(shown["svg"] - shown["box"]) <= 1 and shown["view"] == shown["box"], shown
        assert len(shown["legend"]) == 3 and max(shown["legend"]) <= 0, shown["legend"]
        ticks = shown["ticks"]
        assert len(ticks) >= 2, ticks
        for (a, _, a_right), (b, b_left, _) in zip(ticks, ticks[1:]):
            assert b_left > a_right + 2, f"tick labels {a!r} and {b!r} touch: {ticks}"
        numbers = [int(t) for t, _, _ in ticks]
        assert all(n == 1 or n % 10 == 0 for n in numbers), numbers
    assert len(wide["ticks"]) > len(narrow["ticks"]), (wide["ticks"], narrow["ticks"])
    assert "300" in [t for t, _, _ in wide["ticks"]]
