"""Share links through the API, on PostgreSQL with a real worker: ``POST /shares`` makes a link
(its token once, the database keeping only its hash), ``GET /shares`` lists them, ``POST
/shares/{id}/revoke`` closes one; ``/shared/{token}/...`` opens the job, its loss curve, result
files and scene mesh without any sign-in, nothing else, and answers 404 once the link is revoked
or expired. Wrong links are throttled per client address like wrong sign-ins."""
from __future__ import annotations

import datetime as dt
import hashlib

import httpx
import pytest
import sqlalchemy as sa

from lasst_server_testlib import FAST_OPTIONS


def _scene(service, scannet_pair) -> str:
    mesh, labels = scannet_pair
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _sql(service, statement: str, **params):
    engine = sa.create_engine(service.db_url)
    try:
        with engine.begin() as conn:
            return conn.execute(sa.text(statement), params).all() if statement.lstrip().upper(
            ).startswith("SELECT") else conn.execute(sa.text(statement), params).rowcount
    finally:
        engine.dispose()


@pytest.fixture()
def anonymous(pg_service):
    with httpx.Client(base_url=pg_service.base_url, timeout=30) as client:
        yield client


@pytest.fixture(scope="module")
def done_job(pg_service, scannet_pair, tmp_path_factory):
    """A succeeded 1-iteration job (its worker stopped once it is done)."""
    from lasst_server_testlib import worker_factory_for

    scene_id = _scene(pg_service, scannet_pair)
    r = pg_service.post_job(scene_id, {"floor": "wooden floor"}, iterations=2)
    assert r.status_code == 202, r.text
    with worker_factory_for(pg_service, tmp_path_factory.mktemp("share-worker")) as make:
        make()
        return pg_service.wait_status(r.json()["id"], ("succeeded",), timeout=120)


def test_make_list_open_and_revoke_a_job_link(pg_service, done_job, anonymous, scannet_pair):
    s, job = pg_service, done_job
    # only a signed-in caller makes links
    assert anonymous.post("/shares", json={"kind": "job", "target_id": job["id"]}).status_code == 401
    r = s.client.post("/shares", json={"kind": "job", "target_id": "no-such-job"})
    assert r.status_code == 404 and r.json()["detail"] == "job 'no-such-job' not found", r.text
    for bad in (30, 91 * 86400):
        r = s.client.post("/shares", json={"kind": "job", "target_id": job["id"], "lifetime_s": bad})
        assert r.status_code == 422 and "lifetime_s" in r.json()["detail"], r.text
    r = s.client.post("/shares", json={"kind": "scene", "target_id": job["id"]})
    assert r.status_code == 422, r.text

    r = s.client.post("/shares", json={"kind": "job", "target_id": job["id"]})
    assert r.status_code == 201, r.text
    made = r.json()
    token = made["token"]
    assert len(token) >= 43 and made["url"] == f"/app/shared/{token}"
    assert made["state"] == "active" and made["target_id"] == job["id"]
    lifetime = (dt.datetime.fromisoformat(made["expires_at"])
                - dt.datetime.fromisoformat(made["created_at"]))
    assert lifetime == dt.timedelta(days=7)
    # the database keeps the token's hash, never the token
    rows = _sql(s, "SELECT * FROM shares WHERE id = :id", id=made["id"])
    assert len(rows) == 1 and token not in repr(rows[0])
    assert rows[0]._mapping["token_hash"] == hashlib.sha256(token.encode()).hexdigest()

    # the link opens the job without any sign-in
    view = anonymous.get(f"/shared/{token}")
    assert view.status_code == 200, view.text
    assert view.json()["job_ids"] == [job["id"]] and view.json()["scene_ids"] == [job["scene_id"]]
    shown = anonymous.get(f"/shared/{token}/jobs/{job['id']}").json()
    assert shown["status"] == "succeeded"
    assert shown["results"]["result.glb"] == f"/shared/{token}/jobs/{job['id']}/result.glb"
    for path in (f"/jobs/{job['id']}/result.glb", f"/jobs/{job['id']}/before.png",
                 f"/jobs/{job['id']}/report.json", f"/jobs/{job['id']}/losses",
                 f"/scenes/{job['scene_id']}/mesh.glb"):
        r = anonymous.get(f"/shared/{token}{path}")
        assert r.status_code == 200, (path, r.text)
        assert r.headers["cache-control"] == "no-store", path  # revoking must reach every copy
        assert anonymous.get(path).status_code == 401, path  # the API itself still wants a token
    assert anonymous.get(f"/shared/{token}/jobs/{job['id']}/losses").json()["categories"]
    # nothing else through the same link, and nothing that changes anything
    other_scene = _scene(s, scannet_pair)
    other = s.post_job(other_scene, {"floor": "marble floor"}).json()
    assert anonymous.get(f"/shared/{token}/jobs/{other['id']}").status_code == 404
    assert anonymous.get(f"/shared/{token}/scenes/{other_scene}/mesh.glb").status_code == 404
    assert anonymous.post(f"/shared/{token}/jobs/{job['id']}").status_code == 405
    assert anonymous.post(f"/jobs/{job['id']}/cancel").status_code == 401
    s.client.post(f"/jobs/{other['id']}/cancel")

    # listed (without its token), then revoked: it opens nothing from then on
    listed = s.client.get("/shares", params={"kind": "job", "target_id": job["id"]}).json()["items"]
    assert [x["id"] for x in listed] == [made["id"]] and "token" not in listed[0]
    assert anonymous.get("/shares").status_code == 401
    r = s.client.post(f"/shares/{made['id']}/revoke")
    assert r.status_code == 200 and r.json()["state"] == "revoked", r.text
    for path in ("", f"/jobs/{job['id']}", f"/jobs/{job['id']}/result.glb"):
        r = anonymous.get(f"/shared/{token}{path}")
        assert r.status_code == 404, (path, r.text)
        assert r.json()["detail"] == "this share link does not exist, was revoked or has expired"
    assert s.client.post(f"/shares/{made['id']}/revoke").json()["state"] == "revoked"
    assert s.client.post("/shares/no-such-share/revoke").status_code == 404


def test_an_expired_link_opens_nothing(pg_service, done_job, anonymous):
    s, job = pg_service, done_job
    made = s.client.post("/shares", json={"kind": "job", "target_id": job["id"],
                                          "lifetime_s": 3600}).json()
    assert (dt.datetime.fromisoformat(made["expires_at"])
            - dt.datetime.fromisoformat(made["created_at"])) == dt.timedelta(hours=1)
    assert anonymous.get(f"/shared/{made['token']}").status_code == 200
    # an hour later, as far as the link is concerned
    past = dt.datetime.now(dt.timezone.utc) - dt.timedelta(seconds=1)
    assert _sql(s, "UPDATE shares SET expires_at = :t WHERE id = :id", t=past, id=made["id"]) == 1
    r = anonymous.get(f"/shared/{made['token']}/jobs/{job['id']}/result.glb")
    assert r.status_code == 404, r.status_code
    listed = s.client.get("/shares", params={"target_id": job["id"]}).json()["items"]
    assert {x["id"]: x["state"] for x in listed}[made["id"]] == "expired"


def test_an_experiment_link_opens_its_jobs_only(pg_service, scannet_pair, anonymous):
    s = pg_service
    scene_id = _scene(s, scannet_pair)
    r = s.client.post("/experiments", json={
        "name": "shared matrix", "runs": [{"scene_id": scene_id, "prompts": {"floor": "oak"}}],
        "variants": {"base": {}, "rgb": {"regularization": "rgb"}}, "seeds": [0],
        "iterations": 1, "options": dict(FAST_OPTIONS)})
    assert r.status_code == 202, r.text
    exp = r.json()
    try:
        made = s.client.post("/shares", json={"kind": "experiment", "target_id": exp["id"]}).json()
        token = made["token"]
        view = anonymous.get(f"/shared/{token}").json()
        cells = sorted(c["job_id"] for c in exp["cells"])
        assert view["kind"] == "experiment" and sorted(view["job_ids"]) == cells
        shown = anonymous.get(f"/shared/{token}/experiments/{exp['id']}")
        assert shown.status_code == 200 and shown.json()["name"] == "shared matrix"
        assert shown.json()["links"] == {}
        for job_id in cells:
            assert anonymous.get(f"/shared/{token}/jobs/{job_id}").status_code == 200
        assert anonymous.get(f"/shared/{token}/scenes/{scene_id}/mesh.glb").status_code == 200
        stranger = s.post_job(scene_id, {"floor": "tiles"}).json()
        s.client.post(f"/jobs/{stranger['id']}/cancel")
        assert anonymous.get(f"/shared/{token}/jobs/{stranger['id']}").status_code == 404
        # a job's link does not open its experiment
        job_link = s.client.post("/shares", json={"kind": "job", "target_id": cells[0]}).json()
        assert anonymous.get(
            f"/shared/{job_link['token']}/experiments/{exp['id']}").status_code == 404
    finally:
        s.client.post(f"/experiments/{exp['id']}/cancel")
    # deleting the experiment takes its links with it
    assert s.client.delete(f"/experiments/{exp['id']}").status_code == 204
    assert s.client.get("/shares", params={"target_id": exp["id"]}).json()["items"] == []
    assert anonymous.get(f"/shared/{token}").status_code == 404


def test_wrong_links_are_throttled_per_client(pg_service, done_job):
    """From an address of its own (127.0.0.2): 20 links that do not open, then even a live one
    is refused with 429 and Retry-After until the window ends."""
    s, job = pg_service, done_job
    live = s.client.post("/shares", json={"kind": "job", "target_id": job["id"]}).json()["token"]
    port = s.base_url.rsplit(":", 1)[1]
    transport = httpx.HTTPTransport(local_address="127.0.0.2")
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", transport=transport,
                      timeout=30) as guesser:
        assert guesser.get(f"/shared/{live}").status_code == 200
        for i in range(20):
            assert guesser.get(f"/shared/guess-{i}").status_code == 404
        r = guesser.get(f"/shared/{live}")
        assert r.status_code == 429, r.text
        assert int(r.headers["retry-after"]) >= 1
        assert "too many share links" in r.json()["detail"]
    # another address is not held back
    with httpx.Client(base_url=s.base_url, timeout=30) as other:
        assert other.get(f"/shared/{live}").status_code == 200
