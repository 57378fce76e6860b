"""What a participant reads and practises, and what an admin may change before the study starts:

* the description in sentences ("Make the floor look like: wooden floor. ..."), never the
  stored ``floor: wooden floor; refrigerator: ...`` form (which the exports keep);
* after consent, the instructions page with one practice trial, shown once per participant; its
  answer is no choice: nothing in the results, the exports or the pairs' counts;
* ``PATCH /studies/{id}`` changes group size, catch trials and the completion link until the
  first participant (previews aside) has been handed trials, and answers 409 with the reason
  after; the web app's form does the same.
"""
from __future__ import annotations

import csv
import io
import json
import re

from fastapi.testclient import TestClient

from study_fixtures import TOKEN

AUTH = {"Authorization": f"Bearer {TOKEN}"}
TWO_CATEGORIES = {"refrigerator": "steel refrigerator", "floor": "wooden floor"}
PLAIN = "Make the floor look like: wooden floor. Make the refrigerator look like: steel refrigerator."
SAMPLING = [{"name": "Sampling", "setting_a": {"sampling": "lasst"},
             "setting_b": {"sampling": "text2mesh"}}]


def _world(world, prompt_sets):
    sc = world.scene("scannet", seed=0)
    for p in prompt_sets:
        world.job(sc, p, sampling="lasst")
        world.job(sc, p, sampling="text2mesh")


def _study(c, **kw) -> dict:
    r = c.post("/studies", headers=AUTH, json={"name": "Practice", "comparisons": SAMPLING, **kw})
    assert r.status_code == 201, r.text
    return r.json()


def _config(text: str) -> dict | None:
    m = re.search(r'<script type="application/json" id="trial-config">(.*?)</script>', text, re.S)
    return json.loads(m.group(1)) if m else None


def _prompt(text: str) -> str:
    return re.search(r'<span id="prompt">(.*?)</span>', text, re.S).group(1).strip()


def test_description_in_plain_words_and_one_uncounted_practice(world, app):
    _world(world, [TWO_CATEGORIES])
    admin = TestClient(app)
    sid = _study(admin, group_size=1, groups_per_participant=1)["id"]
    c = TestClient(app)
    r = c.post(f"/study/{sid}/consent", data={"pid": ""}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == f"/study/{sid}/instructions"
    page = c.get(f"/study/{sid}/instructions")
    assert page.status_code == 200 and "How it works" in page.text
    assert "practice trial" in page.text.lower()
    cfg = _config(page.text)
    assert cfg["practice"] is True and cfg["choiceUrl"] == f"/study/{sid}/practice/choice"
    assert _prompt(page.text) == PLAIN
    # The practice's meshes answer to this participant only, under names of their own.
    urls = [cfg["room"], cfg["colors"]["left"], cfg["colors"]["right"]]
    names = [u.rsplit("/", 1)[1] for u in urls]
    assert len(set(names)) == 3
    for url in urls:
        assert c.get(url).status_code == 200
        assert TestClient(app).get(url).status_code == 404
    # A reload shows the same practice.
    assert _config(c.get(f"/study/{sid}/instructions").text)["colors"] == cfg["colors"]
    # Its answer comes back with feedback and is stored as no choice.
    r = c.post(cfg["choiceUrl"], json={"side": "left"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["recorded"] is False and body["next"] == f"/study/{sid}/trial"
    assert "not counted" in body["feedback"]
    assert c.post(cfg["choiceUrl"], json={"side": "up"}).status_code == 422
    assert admin.get(f"/studies/{sid}", headers=AUTH).json()["choices"] == 0
    # Shown once: the instructions now lead to the trial, and so does the consent page.
    r = c.get(f"/study/{sid}/instructions", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == f"/study/{sid}/trial"
    trial = c.get(f"/study/{sid}/trial")
    tcfg = _config(trial.text)
    assert "practice" not in tcfg and _prompt(trial.text) == PLAIN
    assert not set(u.rsplit("/", 1)[1] for u in tcfg["colors"].values()) & set(names[1:])
    assert c.post(f"/study/{sid}/choice", json={"trial": tcfg["trial"], "side": "right",
                                                 "response_ms": 900}).status_code == 201
    rows = list(csv.DictReader(io.StringIO(
        admin.get(f"/studies/{sid}/choices.csv", headers=AUTH).text)))
    assert len(rows) == 1 and rows[0]["chosen_side"] == "right"
    assert rows[0]["prompt"] == "floor: wooden floor; refrigerator: steel refrigerator"
    detail = admin.get(f"/studies/{sid}", headers=AUTH).json()
    assert detail["choices"] == 1 and [p["judged"] for p in detail["pairs"]] == [1]
    assert [p["assigned"] for p in detail["pairs"]] == [1]
    # Someone who never consented has no practice to answer.
    assert TestClient(app).post(cfg["choiceUrl"], json={"side": "left"}).status_code == 403
    # A participant typing their code in another browser goes on to the trial, not the practice.
    other = TestClient(app)
    r = other.post(f"/study/{sid}/resume", data={"code": c.cookies.get("participant")},
                   follow_redirects=False)
    assert r.headers["location"] == f"/study/{sid}/trial"


def test_admin_changes_the_design_until_the_first_participant_starts(world, app):
    _world(world, [{"floor": f"floor {i}"} for i in range(6)])
    admin = TestClient(app)
    st = _study(admin, group_size=2, groups_per_participant=1)
    sid = st["id"]
    url = f"/studies/{sid}"
    for body, says in [({}, "nothing to change"), ({"group_size": 0}, "group_size"),
                       ({"completion_url": "javascript:alert(1)"}, "http(s) URL"),
                       ({"comparisons": []}, "comparisons")]:
        r = admin.patch(url, headers=AUTH, json=body)
        assert r.status_code == 422 and says in r.json()["detail"], (body, r.text)
    # A preview and a consent alone do not fix the design.
    r = admin.get(f"/study/{sid}?preview=1", headers=AUTH, follow_redirects=False)
    assert r.status_code == 303
    preview = TestClient(app)
    preview.get(f"/study/{sid}?preview=1&token={TOKEN}")
    assert preview.get(f"/study/{sid}/trial").status_code == 200
    newcomer = TestClient(app)
    newcomer.post(f"/study/{sid}/consent", data={"pid": ""})
    r = admin.patch(url, headers=AUTH, json={
        "group_size": 3, "catch_trials": 1, "completion_url": "https://example.org/done?c={code}"})
    assert r.status_code == 200, r.text
    assert (r.json()["group_size"], r.json()["catch_trials"]) == (3, 1)
    assert r.json()["completion_url"] == "https://example.org/done?c={code}"
    # The first group is drawn under the new design: 3 regular trials and 1 catch trial.
    page = newcomer.get(f"/study/{sid}/trial")
    assert "Trial 1 of 4" in page.text
    # From now on the design is fixed, with the reason; the status still changes.
    r = admin.patch(url, headers=AUTH, json={"group_size": 5})
    assert r.status_code == 409
    assert "before the first participant starts trials" in r.json()["detail"]
    assert "1 participant has started" in r.json()["detail"]
    r = admin.patch(url, headers=AUTH, json={"completion_url": None})
    assert r.status_code == 409
    assert admin.get(url, headers=AUTH).json()["group_size"] == 3
    assert admin.patch(url, headers=AUTH, json={"status": "paused"}).json()["status"] == "paused"


def test_web_app_design_form(world, app):
    _world(world, [{"floor": f"floor {i}"} for i in range(3)])
    admin = TestClient(app)
    sid = _study(admin, group_size=2, groups_per_participant=1)["id"]
    web = TestClient(app)
    login = web.get("/app/login")
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', login.text).group(1)
    assert web.post("/app/login", data={"csrf_token": csrf, "token": TOKEN, "next": "/app/"},
                    follow_redirects=False).status_code == 303
    page = web.get(f"/app/studies/{sid}")
    assert 'id="group-size"' in page.text
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', page.text).group(1)
    form = {"csrf_token": csrf, "group_size": "1", "catch_trials": "2", "completion_url": ""}
    r = web.post(f"/app/studies/{sid}/design", data={**form, "group_size": "many"})
    assert r.status_code == 422 and "group size must be a whole number" in r.text
    assert 'value="many"' in r.text
    r = web.post(f"/app/studies/{sid}/design", data={**form, "completion_url": "ftp://x"})
    assert r.status_code == 422 and "http(s) URL" in r.text
    r = web.post(f"/app/studies/{sid}/design", data=form, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == f"/app/studies/{sid}?saved=1"
    assert admin.get(f"/studies/{sid}", headers=AUTH).json()["catch_trials"] == 2
    assert "Saved." in web.get(r.headers["location"]).text
    p = TestClient(app)
    p.post(f"/study/{sid}/consent", data={"pid": ""})
    p.get(f"/study/{sid}/trial")
    r = web.post(f"/app/studies/{sid}/design", data={**form, "group_size": "2"})
    assert r.status_code == 409 and "1 participant has started" in r.text
    assert admin.get(f"/studies/{sid}", headers=AUTH).json()["group_size"] == 1
    page = web.get(f"/app/studies/{sid}")
    assert 'id="design-locked"' in page.text
    assert re.search(r'id="group-size"[^>]*readonly', page.text)


def test_no_practice_before_there_are_rooms(world, app):
    admin = TestClient(app)
    sid = _study(admin, allow_empty=True)["id"]
    c = TestClient(app)
    r = c.post(f"/study/{sid}/consent", data={"pid": ""}, follow_redirects=False)
    assert r.headers["location"] == f"/study/{sid}/instructions"
    r = c.get(f"/study/{sid}/instructions", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == f"/study/{sid}/trial"
    r = c.post(f"/study/{sid}/practice/choice", json={"side": "left"})
    assert r.status_code == 409 and "no rooms to practise on" in r.json()["detail"]
    r = c.post(f"/study/{sid}/practice/choice", json={"side": "left", "trial": "x"})
    assert r.status_code == 422
