"""The web app's form for a study over methods: each scene's methods with results, the pairs
the chosen methods give before the study is created, and the study it creates."""
from __future__ import annotations

import re

import httpx

from results_fixtures import TOKEN
from test_method_study_browser import METHODS, _world


def _csrf(html: str) -> str:
    return re.search(r'name="csrf_token" value="([^"]+)"', html).group(1)


def test_the_form_lists_methods_and_counts_pairs(fresh, client, served, scans, written,
                                                 results_env):
    _world(client, scans, written, results_env)
    c = httpx.Client(base_url=served, timeout=120)
    login = c.get("/app/login")
    assert c.post("/app/login", data={"token": TOKEN, "csrf_token": _csrf(login.text),
                                      "next": "/app/studies"}).status_code == 303
    form = c.get("/app/method-studies/new")
    assert form.status_code == 200
    row = re.search(r"scene0470_00</a></td>\s*<td>(.*?)</td>", form.text, re.S).group(1)
    assert [m for m in METHODS if f"{m} (1)" in row] == METHODS
    data = {"csrf_token": _csrf(form.text), "name": "four methods", "methods": METHODS,
            "reference": "", "group_size": "6", "catch_trials": "1", "action": "count"}
    counted = c.post("/app/method-studies/new", data=data)
    assert counted.status_code == 200
    assert re.search(r"These methods give <strong>6</strong> pair\(s\) over 1 ", counted.text)
    against = c.post("/app/method-studies/new", data={**data, "reference": "lasst"})
    assert "<strong>3</strong> pair(s)" in against.text
    bad = c.post("/app/method-studies/new", data={**data, "methods": ["lasst"]})
    assert bad.status_code == 422 and 'id="design-error"' in bad.text
    created = c.post("/app/method-studies/new", data={**data, "action": "create"},
                     follow_redirects=False)
    assert created.status_code == 303, created.text
    study = c.get(created.headers["location"])
    assert study.status_code == 200 and "four methods" in study.text
    assert client.get(f"/studies/{created.headers['location'].rsplit('/', 1)[1]}"
                      ).json()["status"] == "open"
