"""Two conditions' trials are indistinguishable in everything a participant receives, and an
excluded participant is visible on the study page with a Table 1 that matches results.csv.

Blindness: two rooms of one geometry, the same prompt, A and B of one comparison; the draw puts
A on the left in one trial and on the right in the other, so each side's payload is condition A
once and condition B once. Every response of the two trials (page, config, room, colours, the
choice's answer) is compared in status, headers, names' shapes, sizes and JSON.
"""
from __future__ import annotations

import csv
import io
import json
import re

from fastapi.testclient import TestClient
from sqlalchemy import select

from study_fixtures import TOKEN

AUTH = {"Authorization": f"Bearer {TOKEN}"}
SAMPLING = [{"name": "Sampling", "setting_a": {"sampling": "lasst"},
             "setting_b": {"sampling": "text2mesh"}}]
HEX = re.compile(r"[0-9a-f]{32}")


def _config(text: str) -> dict:
    return json.loads(re.search(r'id="trial-config">(.*?)</script>', text, re.S).group(1))


def _headers(r) -> list[tuple[str, str]]:
    return sorted((k, v) for k, v in r.headers.items() if k != "date")


def _shape(value):
    """A response's JSON with its opaque names replaced by their length (names differ, their
    form may not)."""
    if isinstance(value, dict):
        return {k: _shape(v) for k, v in value.items()}
    if isinstance(value, str):
        return HEX.sub(lambda m: f"<{len(m.group(0))}>", value)
    return value


def test_two_conditions_trials_are_indistinguishable(world, app, session):
    from study_app.models import Pair, Trial

    for _ in range(2):
        scene = world.scene("scannet", seed=0)   # one geometry, two scenes
        world.job(scene, {"floor": "a wooden floor"}, sampling="lasst")
        world.job(scene, {"floor": "a wooden floor"}, sampling="text2mesh")
    admin = TestClient(app)
    r = admin.post("/studies", headers=AUTH, json={"name": "Blind", "comparisons": SAMPLING,
                                                   "group_size": 2, "groups_per_participant": 1})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    c = TestClient(app)
    c.post(f"/study/{sid}/consent", data={"pid": ""})
    c.post(f"/study/{sid}/practice/choice", json={"side": "left"})
    seen = []
    for _ in range(2):
        page = c.get(f"/study/{sid}/trial", headers={"Accept-Encoding": "gzip"})
        cfg = _config(page.text)
        room = c.get(cfg["room"], headers={"Accept-Encoding": "gzip"})
        left = c.get(cfg["colors"]["left"], headers={"Accept-Encoding": "gzip"})
        right = c.get(cfg["colors"]["right"], headers={"Accept-Encoding": "gzip"})
        choice = c.post(f"/study/{sid}/choice", json={"trial": cfg["trial"], "side": "left",
                                                       "response_ms": 1000})
        trial = session.scalar(select(Trial).where(Trial.token == cfg["trial"]))
        seen.append({"page": page, "cfg": cfg, "room": room, "left": left, "right": right,
                     "choice": choice, "a_on_left": trial.a_on_left})
    one, two = seen
    # The draw put A on the left once and on the right once: each side shows both conditions.
    assert one["a_on_left"] != two["a_on_left"]
    for key in ("page", "room", "left", "right", "choice"):
        assert one[key].status_code == two[key].status_code, key
        assert _headers(one[key]) == _headers(two[key]) or key == "page", key
        assert len(one[key].content) == len(two[key].content) or key == "page", key
    # The page: the same bytes but for the opaque names and the trial's position.
    def page_shape(r):
        text = HEX.sub("<name>", r.text)
        text = re.sub(r'"shownMs": \d+', "<clock>", text)   # time since first shown
        return re.sub(r"Trial \d of|value=\"\d\"|\"position\": \d", "<pos>", text)
    assert page_shape(one["page"]) == page_shape(two["page"])
    assert [k for k, v in _headers(one["page"]) if k != "content-length"] == \
        [k for k, v in _headers(two["page"]) if k != "content-length"]
    cfg_one, cfg_two = (dict(s["cfg"], position=0, shownMs=0) for s in seen)
    assert _shape(cfg_one) == _shape(cfg_two)
    assert one["choice"].json().keys() == two["choice"].json().keys()
    assert _shape(one["choice"].json()) == _shape(two["choice"].json())
    # The colours themselves differ (they are what a participant judges), nothing else does.
    assert one["left"].content != one["right"].content
    assert one["left"].headers.get("content-encoding") == "identity"
    assert "etag" not in one["left"].headers and "last-modified" not in one["left"].headers
    pairs = session.scalars(select(Pair).where(Pair.study_id == sid)).all()
    secrets = {p.asset_a for p in pairs} | {p.asset_b for p in pairs} | \
        {p.job_a_id for p in pairs} | {p.job_b_id for p in pairs}
    for s in seen:
        for r in (s["page"], s["choice"]):
            assert not any(x in r.text for x in secrets)
        assert not any(x in u for u in (s["cfg"]["room"], *s["cfg"]["colors"].values())
                       for x in secrets)


def _login(app) -> TestClient:
    web = TestClient(app)
    login = web.get("/app/login")
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', login.text).group(1)
    assert web.post("/app/login", data={"csrf_token": csrf, "token": TOKEN, "next": "/app/"},
                    follow_redirects=False).status_code == 303
    return web


def _page_table(html: str) -> dict[tuple[str, str], tuple[int, int]]:
    body = re.search(r'<table class="list" id="table1">.*?<tbody>(.*?)</tbody>', html, re.S).group(1)
    out = {}
    for row in re.findall(r"<tr>(.*?)</tr>", body, re.S):
        cells = re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)
        out[(cells[0], cells[1])] = (int(cells[2]), int(cells[3]))
    return out


def _csv_table(text: str) -> dict[tuple[str, str], tuple[int, int]]:
    out = {}
    for row in csv.DictReader(io.StringIO(text)):
        for col in ("scannet", "all"):
            out[(row["comparison"], col)] = (int(row[f"{col}_n"]), int(row[f"{col}_k"]))
    return out


def test_excluded_participant_on_the_study_page(world, app, session):
    from study_app.models import Trial

    scene = world.scene("scannet", seed=0)
    for i in range(4):
        world.job(scene, {"floor": f"floor {i}"}, sampling="lasst")
        world.job(scene, {"floor": f"floor {i}"}, sampling="text2mesh")
    admin = TestClient(app)
    sid = admin.post("/studies", headers=AUTH, json={
        "name": "Exclusion", "comparisons": SAMPLING, "group_size": 4,
        "groups_per_participant": 1, "catch_trials": 2}).json()["id"]
    codes = []
    for fails in (True, False):
        c = TestClient(app)
        c.post(f"/study/{sid}/consent", data={"pid": ""})
        codes.append(c.cookies.get("participant"))
        while (page := c.get(f"/study/{sid}/trial")) and "trial-config" in page.text:
            cfg = _config(page.text)
            trial = session.scalar(select(Trial).where(Trial.token == cfg["trial"]))
            side = "left"
            if trial.is_catch:   # the stylised room is A; failing picks the original
                side = "left" if trial.a_on_left != fails else "right"
            assert c.post(f"/study/{sid}/choice", json={"trial": cfg["trial"], "side": side,
                                                         "response_ms": 900}).status_code == 201
            session.expire_all()
    failed, kept = codes
    web = _login(app)

    def check(csv_query: str = ""):
        html = web.get(f"/app/studies/{sid}").text
        table = _page_table(html)
        assert table == _csv_table(admin.get(f"/studies/{sid}/results.csv{csv_query}",
                                             headers=AUTH).text)
        return html, table

    html, table = check()
    assert table[("Sampling", "all")][0] == 4, admin.get(f"/studies/{sid}", headers=AUTH).json()["participants"]  # only the kept participant's choices
    assert "excluded: <b>1</b> (1 for catch-trial failures" in html
    row = re.search(rf'<tr data-participant="{failed}">(.*?)</tr>', html, re.S).group(1)
    assert "excluded (catch trials)" in row and "2 of 2" in row
    assert "counted" in re.search(rf'<tr data-participant="{kept}">(.*?)</tr>', html, re.S).group(1)
    # Include them: recorded, every table follows; and back to the rule.
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', html).group(1)
    r = web.post(f"/app/studies/{sid}/participants/{failed}/exclusion",
                 data={"csrf_token": csrf, "decision": "include"}, follow_redirects=False)
    assert r.status_code == 303
    html, table = check()
    assert table[("Sampling", "all")][0] == 8
    assert "counted (included by you)" in html
    rows = list(csv.DictReader(io.StringIO(admin.get(f"/studies/{sid}/participants.csv",
                                                     headers=AUTH).text)))
    assert {r["participant"]: r["excluded"] for r in rows} == {failed: "0", kept: "0"}
    web.post(f"/app/studies/{sid}/participants/{failed}/exclusion",
             data={"csrf_token": csrf, "decision": "rule"})
    assert check()[1][("Sampling", "all")][0] == 4
    # Without exclusion (the rule switched off in the settings form): everyone counts.
    r = web.post(f"/app/studies/{sid}/design",
                 data={"csrf_token": csrf, "max_catch_failure_rate": "0.25"}, follow_redirects=False)
    assert r.status_code == 303, r.text
    html, table = check("?exclude=false")
    assert table[("Sampling", "all")][0] == 8 and "the exclusion rule is off" in html
    assert admin.get(f"/studies/{sid}", headers=AUTH).json()["counts"]["participants"][
        "excluded"] == 0
