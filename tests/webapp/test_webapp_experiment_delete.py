"""The experiment page's "Delete" button against the real service: signed in, the form post
deletes the experiment with its jobs (as ``DELETE /experiments/{id}``) and returns to the list;
without the CSRF token it is refused and nothing changes."""
from __future__ import annotations

import re

import httpx

from experiment_rooms import OPTIONS, write_rooms
from lasst_server_testlib import TOKEN


def _csrf(html: str) -> str:
    m = re.search(r'name="csrf_token" value="([^"]+)"', html)
    assert m, "no CSRF field on the page"
    return m.group(1)


def test_the_delete_button(webapp_service, tmp_path):
    s = webapp_service
    room = write_rooms(tmp_path / "rooms")["b"]
    r = s.upload_scene(room["mesh"], room["labels"], dataset="scannet")
    assert r.status_code == 201, r.text
    r = s.client.post("/experiments", json={
        "name": "to delete", "runs": [{"scene_id": r.json()["id"],
                                      "prompts": {"floor": "wooden floor"}}],
        "variants": {"base": {}}, "seeds": [0], "iterations": 3000, "options": dict(OPTIONS)})
    assert r.status_code == 202, r.text
    exp = r.json()
    job_id = exp["cells"][0]["job_id"]
    with httpx.Client(base_url=s.base_url, timeout=30) as c:
        page = c.get("/app/login")
        c.post("/app/login", data={"token": TOKEN, "csrf_token": _csrf(page.text)})
        page = c.get(f"/app/experiments/{exp['id']}")
        assert page.status_code == 200 and f"/app/experiments/{exp['id']}/delete" in page.text
        assert c.post(f"/app/experiments/{exp['id']}/delete").status_code == 403
        assert s.client.get(f"/experiments/{exp['id']}").status_code == 200
        r = c.post(f"/app/experiments/{exp['id']}/delete", data={"csrf_token": _csrf(page.text)})
        assert r.status_code == 303 and r.headers["location"] == "/app/experiments", r.text
    assert s.client.get(f"/experiments/{exp['id']}").status_code == 404
    assert s.client.get(f"/jobs/{job_id}").status_code == 404
    assert not list((s.data_dir / "results").glob(f"*{job_id}*"))
