"""Sign-in, session cookie and CSRF of the web app against the real service (no browser)."""
from __future__ import annotations

import json
import re
import time

import httpx
import pytest

from lasst_server_testlib import TOKEN

from server.core import auth

PAGES = ["/app", "/app/scenes", "/app/jobs", "/app/scenes/{scene}", "/app/jobs/{job}"]
DATA = ["/app/jobs/progress.json?ids={job}", "/jobs/{job}", "/scenes/{scene}",
        "/scenes/{scene}/mesh.glb"]
FORMS = ["/app/scenes", "/app/scenes/{scene}/jobs", "/app/jobs/{job}/cancel", "/app/logout",
         "/app/login"]


def _csrf(html: str) -> str:
    m = re.search(r'name="csrf_token" value="([^"]+)"', html)
    assert m, "no CSRF field on the page"
    return m.group(1)


def sign_in(base: str) -> httpx.Client:
    c = httpx.Client(base_url=base, timeout=30)
    page = c.get("/app/login")
    assert page.status_code == 200 and "Sign in" in page.text
    r = c.post("/app/login", data={"token": TOKEN, "csrf_token": _csrf(page.text),
                                   "next": "/app/jobs"})
    assert r.status_code == 303 and r.headers["location"] == "/app/jobs", r.text
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    assert TOKEN not in cookie
    return c


@pytest.fixture(scope="module")
def ids(webapp_service, small_room):
    _, mesh, labels = small_room
    r = webapp_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    scene = r.json()["id"]
    job = webapp_service.post_job(scene, {"floor": "a wooden floor"}, iterations=3000).json()["id"]
    webapp_service.client.post(f"/jobs/{job}/cancel")
    return {"scene": scene, "job": job}


def test_signed_out_pages_redirect_and_data_is_refused(webapp_service, ids):
    with httpx.Client(base_url=webapp_service.base_url, timeout=30) as c:
        for path in PAGES:
            r = c.get(path.format(**ids))
            if path == "/app":
                r = c.get(r.headers["location"])
            assert r.status_code == 303, (path, r.status_code)
            assert r.headers["location"].startswith("/app/login"), path
        r = c.get("/app/scenes", follow_redirects=True)
        assert r.url.path == "/app/login" and "API token" in r.text
        for path in DATA:
            r = c.get(path.format(**ids))
            assert r.status_code == 401, (path, r.status_code)
        # One way in: the API token opens the pages too, a wrong one does not.
        r = c.get("/app/scenes", headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200 and "Scenes" in r.text
        r = c.get("/app/scenes", headers={"Authorization": "Bearer not-the-token"})
        assert r.status_code == 303


def test_the_session_cookie_is_a_way_into_the_json_api(webapp_service, ids):
    """The API's routes take the web app's session like the bearer token; a state-changing call
    by cookie needs the session's CSRF token (header or form field), else 403 and nothing
    changes."""
    c = sign_in(webapp_service.base_url)
    try:
        assert c.get(f"/jobs/{ids['job']}").json()["id"] == ids["job"]
        assert c.get("/scenes").status_code == 200
        csrf = _csrf(c.get("/app/jobs").text)
        before = webapp_service.count_rows("jobs")
        body = {"scene_id": ids["scene"], "prompts": {"floor": "marble"}, "iterations": 1}
        r = c.post("/jobs", json=body)
        assert r.status_code == 403 and "security token" in r.json()["detail"]
        r = c.post("/jobs", json=body, headers={"X-CSRF-Token": "forged"})
        assert r.status_code == 403
        assert webapp_service.count_rows("jobs") == before
        r = c.post(f"/jobs/{ids['job']}/cancel", headers={"X-CSRF-Token": csrf})
        assert r.status_code in (202, 409), r.text
        r = c.delete(f"/jobs/{ids['job']}")
        assert r.status_code == 403
        # A wrong bearer token is refused even with a valid session beside it.
        r = c.get(f"/jobs/{ids['job']}", headers={"Authorization": "Bearer nope"})
        assert r.status_code == 401
    finally:
        c.close()


def test_every_form_post_without_csrf_is_refused(webapp_service, ids, small_room):
    _, mesh, labels = small_room
    before = (webapp_service.count_rows("scenes"), webapp_service.count_rows("jobs"))
    job_form = {"category": ["floor"], "prompt": ["stone"], "sampling": "lasst", "mask": "gt",
                "regularization": "hsv", "iterations": "2", "seed": "0"}
    signed_in = sign_in(webapp_service.base_url)
    anonymous = httpx.Client(base_url=webapp_service.base_url, timeout=30)
    try:
        for client, who in ((anonymous, "signed out"), (signed_in, "signed in")):
            for path in FORMS:
                url = path.format(**ids)
                for token in (None, "forged-token"):
                    data = dict(job_form) if "jobs" in url and "cancel" not in url else {"token": TOKEN}
                    if token:
                        data["csrf_token"] = token
                    if url == "/app/scenes":
                        files = {"mesh": (mesh.name, mesh.read_bytes()),
                                 "labels": (labels.name, labels.read_bytes())}
                        r = client.post(url, data=data if token else {}, files=files)
                    else:
                        r = client.post(url, data=data)
                    assert r.status_code == 403, (who, url, token, r.status_code, r.text[:200])
                    assert "security token" in r.text or "signed out" in r.text, r.text[:300]
        # The header works for scripts only with the right value.
        r = signed_in.post("/app/scenes", headers={"X-CSRF-Token": "nope", "Accept": "application/json"},
                           files={"mesh": (mesh.name, mesh.read_bytes())})
        assert r.status_code == 403 and "security token" in r.json()["detail"]
        # Still signed in after all that (logout without the token did nothing).
        assert signed_in.get("/app/scenes").status_code == 200
    finally:
        anonymous.close()
        signed_in.close()
    assert (webapp_service.count_rows("scenes"), webapp_service.count_rows("jobs")) == before
    assert webapp_service.client.get(f"/jobs/{ids['job']}").json()["status"] == "cancelled"
    assert not list((webapp_service.data_dir / "uploads").glob("staging-*"))


def test_wrong_token_and_sign_out(webapp_service, ids):
    with httpx.Client(base_url=webapp_service.base_url, timeout=30) as c:
        page = c.get("/app/login")
        r = c.post("/app/login", data={"token": "not-the-token", "csrf_token": _csrf(page.text)})
        assert r.status_code == 401 and "That is not this server" in r.text
        assert "lasst_app_session" not in r.headers.get("set-cookie", "")
    c = sign_in(webapp_service.base_url)
    try:
        page = c.get("/app/jobs")
        assert page.status_code == 200 and "Sign out" in page.text
        assert page.headers["cache-control"] == "no-store"
        assert "script-src 'self' 'sha256-" in page.headers["content-security-policy"]
        for path in PAGES[1:]:
            html = c.get(path.format(**ids)).text
            assert TOKEN not in html, path
        r = c.post("/app/logout", data={"csrf_token": _csrf(page.text)})
        assert r.status_code == 303 and r.headers["location"] == "/app/login"
        assert c.get("/app/jobs").status_code == 303
    finally:
        c.close()
    log = (webapp_service.logs / "api.log").read_text()
    assert "/app/login" in log  # the access log is on, and still never shows the token
    assert TOKEN not in log


def test_session_cookie_is_signed_with_the_token():
    sess, cookie = auth.issue_sign_in("token-a")
    assert auth.read_sign_in(cookie, "token-a") == sess
    assert auth.read_sign_in(cookie, "token-b") is None  # a new token signs everybody out
    payload, mac = cookie.split(".")
    assert auth.read_sign_in(payload[:-2] + "AA." + mac, "token-a") is None
    old = auth.issue_sign_in("token-a", now=time.time() - auth.SIGN_IN_MAX_AGE_S - 5)[1]
    assert auth.read_sign_in(old, "token-a") is None
    assert auth.safe_next("//evil.example/app/") == "/app/scenes"
    assert auth.safe_next("/app/jobs/1") == "/app/jobs/1"


def test_forms_work_without_javascript(webapp_service, small_room):
    """Plain form posts: upload, a refused job shown on the page, a job submitted twice is one job."""
    _, mesh, labels = small_room
    c = sign_in(webapp_service.base_url)
    try:
        csrf = _csrf(c.get("/app/scenes").text)
        files = {"mesh": (mesh.name, mesh.read_bytes()), "labels": (labels.name, labels.read_bytes())}
        r = c.post("/app/scenes", data={"csrf_token": csrf, "dataset": "scannet", "name": "Plain"},
                   files=files)
        assert r.status_code == 303 and r.headers["location"].startswith("/app/scenes/"), r.text[:300]
        scene_url = r.headers["location"]
        page = c.get(scene_url)
        assert "Plain" in page.text and "wall (800)" in page.text
        key = re.search(r'name="idempotency_key" value="([^"]+)"', page.text).group(1)
        form = {"csrf_token": _csrf(page.text), "idempotency_key": key, "category": ["floor", "sofa"],
                "prompt": ["a stone floor", ""], "sampling": "text2mesh", "mask": "gt",
                "regularization": "none", "iterations": "2", "seed": "3",
                "options": "image_size = 64\nmax_views = 6\nmin_views = 3\nsearch_candidates = 30"}
        r = c.post(f"{scene_url}/jobs", data=form)
        assert r.status_code == 422 and "write a prompt for sofa" in r.text
        assert 'value="a stone floor"' in r.text  # what was typed is kept
        form["prompt"] = ["a stone floor", "a leather sofa"]
        form["mask"] = "predicted"
        r = c.post(f"{scene_url}/jobs", data=form)
        assert r.status_code == 422 and "predicted labels" in r.text
        form["mask"] = "gt"
        first = c.post(f"{scene_url}/jobs", data=form)
        again = c.post(f"{scene_url}/jobs", data=form)  # a double click
        assert first.status_code == again.status_code == 303
        assert first.headers["location"] == again.headers["location"]
        job_id = first.headers["location"].rsplit("/", 1)[1]
        job = webapp_service.client.get(f"/jobs/{job_id}").json()
        assert job["prompts"] == {"floor": "a stone floor", "sofa": "a leather sofa"}
        assert (job["settings"]["sampling"], job["settings"]["regularization"],
                job["settings"]["iterations"], job["settings"]["seed"],
                job["settings"]["image_size"]) == ("text2mesh", "none", 2, 3, 64)
        job = webapp_service.wait_status(job_id, ("succeeded",), timeout=180)
        progress = c.get(f"/app/jobs/progress.json?ids={job_id},nope").json()["jobs"]
        assert progress[0]["percent"] == 100 and progress[0]["status_text"] == "Done"
        assert progress[1] == {"id": "nope", "missing": True}
        job_page = c.get(f"/app/jobs/{job_id}").text
        for name in ("result.obj", "result.glb", "result.ply"):
            assert f'href="/jobs/{job_id}/{name}"' in job_page, name
        assert "Restyled mesh (GLB, for Blender, Unity or a web viewer)" in job_page
        glb = c.get(f"/jobs/{job_id}/result.glb")  # the API's route, by the session cookie
        assert glb.status_code == 200 and glb.content[:4] == b"glTF"
        assert glb.headers["content-type"] == "model/gltf-binary"
        assert glb.content == webapp_service.client.get(f"/jobs/{job_id}/result.glb").content
        assert c.get(f"/jobs/{job_id}/result.ply").content[:3] == b"ply"
        # The 3D views' meshes are the API's GLBs, by the session cookie too.
        config = json.loads(re.search(r'id="page-config">(.*?)</script>', job_page).group(1))
        scene_id = scene_url.rsplit("/", 1)[1]
        assert config["mesh"] == f"/scenes/{scene_id}/mesh.glb"
        assert config["result"] == f"/jobs/{job_id}/result.glb"
        for url in (config["mesh"], config["result"]):
            assert c.get(url).content[:4] == b"glTF", url
        assert c.get(f"/jobs/{job_id}/secrets.txt").status_code == 404
        missing = c.get("/app/jobs/00000000-0000-0000-0000-000000000000")
        assert missing.status_code == 404 and "not found" in missing.text
    finally:
        c.close()


def test_plain_form_upload_predicts_labels(webapp_service, tmp_path):
    """An unlabelled scan with "Labels come from: a prediction"; the empty file input a plain
    form sends is ignored, and the scene page says how the labels were made."""
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_ply

    mesh = write_scan_ply(make_scan_room(seed=4), tmp_path / "my_scan.ply", textured=False)
    c = sign_in(webapp_service.base_url)
    try:
        csrf = _csrf(c.get("/app/scenes").text)
        # As a browser sends the form: every input, the empty ones as filename="" parts.
        boundary = "----lasst-form-boundary"
        parts = [("csrf_token", None, csrf.encode()), ("labels_source", None, b"auto"),
                 ("name", None, b"My scan"), ("mesh", mesh.name, mesh.read_bytes()),
                 ("labels", "", b""), ("predicted_labels", "", b"")]
        body = b"".join(
            f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"'.encode()
            + (b"" if filename is None else f'; filename="{filename}"\r\n'
               "Content-Type: application/octet-stream".encode())
            + b"\r\n\r\n" + content + b"\r\n" for name, filename, content in parts
        ) + f"--{boundary}--\r\n".encode()
        r = c.post("/app/scenes", content=body,
                   headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
        assert r.status_code == 303, r.text[:300]
        page = c.get(r.headers["location"]).text
        assert "Labels predicted on upload: floor, walls and ceiling from the geometry" in page
        assert "ceiling (" in page and "floor (" in page and "wall (" in page
        scene_id = r.headers["location"].rsplit("/", 1)[1]
        api = webapp_service.client.get(f"/scenes/{scene_id}").json()
        assert api["labels_provenance"]["structure"]["up_axis"] == "+z"
        r = c.post("/app/scenes", data={"csrf_token": _csrf(page), "labels_source": "guess"},
                   files={"mesh": (mesh.name, mesh.read_bytes())})
        assert r.status_code == 422 and "labels come from a file or" in r.text
    finally:
        c.close()


def test_missing_things_show_the_error_page_and_data_answers_json(webapp_service, ids):
    """A page or a button that meets a service error shows the signed-in error page with the
    error's status; the data endpoints the scripts poll answer the API's JSON."""
    nobody = "00000000-0000-0000-0000-000000000000"
    c = sign_in(webapp_service.base_url)
    try:
        for path in (f"/app/scenes/{nobody}", f"/app/jobs/{nobody}", f"/app/experiments/{nobody}",
                     f"/app/studies/{nobody}"):
            r = c.get(path)
            assert r.status_code == 404, (path, r.status_code)
            assert r.headers["content-type"].startswith("text/html"), path
            assert "<title>Not available · lasst</title>" in r.text, path
            message = re.search(r'role="alert">([^<]+)</p>', r.text)
            assert message and ("not found" in message.group(1) or "no such" in message.group(1))
            assert "Sign out" in r.text, path
            assert r.headers["cache-control"] == "no-store", path
        csrf = _csrf(c.get("/app/jobs").text)
        r = c.post(f"/app/jobs/{nobody}/cancel", data={"csrf_token": csrf})
        assert r.status_code == 404 and "<title>Not available · lasst</title>" in r.text
        r = c.get(f"/app/experiments/{nobody}/status.json")
        assert r.status_code == 404 and r.headers["content-type"] == "application/json"
        assert "not found" in r.json()["detail"]
    finally:
        c.close()


def test_the_web_app_serves_no_file_the_api_serves(webapp_service, ids):
    """The pages link to the API's files; the web app's own routes are pages, buttons and the
    JSON its scripts poll."""
    from fastapi.routing import APIRoute

    from server.webapp.app import create_app
    from study_app.web import method_studies, studies

    app = create_app((method_studies.router, studies.router))
    # an included router stands in the app's routes as one entry holding the router's own
    routes = [r for entry in app.routes
              for r in getattr(getattr(entry, "original_router", None), "routes", [entry])]
    paths = [r.path for r in routes if isinstance(r, APIRoute)]
    assert {"/jobs/{job_id}", "/studies/{study_id}", "/experiments/{experiment_id}/study"
            } <= set(paths), paths
    assert not [p for p in paths if p.endswith((".csv", ".png", ".glb", ".obj", ".ply", ".bin"))]
    assert not [p for p in paths if "/files/" in p]
    c = sign_in(webapp_service.base_url)
    nobody = "00000000-0000-0000-0000-000000000000"
    try:
        for name in ("table2.csv", "runs.csv", "secrets.txt"):
            assert c.get(f"/app/experiments/{nobody}/{name}").status_code == 404, name
        job_page = c.get(f"/app/jobs/{ids['job']}").text
        assert "/app/jobs/" + ids["job"] + "/files/" not in job_page
    finally:
        c.close()
