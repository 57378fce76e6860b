"""``DELETE /scenes/{id}`` and ``DELETE /jobs/{id}`` on PostgreSQL and SQLite, with a real worker:
rows and files go, a retry is harmless, a running job is stopped, a study's job is refused,
and ``LASST_RESULT_TTL_DAYS`` sweeps old results."""
from __future__ import annotations

import time
import uuid

import sqlalchemy as sa


def _scene(service, scannet_pair) -> str:
    mesh, labels = scannet_pair
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _rows(service, table: str, column: str, value: str) -> int:
    engine = sa.create_engine(service.db_url)
    try:
        with engine.connect() as conn:
            return int(conn.execute(sa.text(f"SELECT count(*) FROM {table} WHERE {column} = :v"),
                                    {"v": value}).scalar())
    finally:
        engine.dispose()


def _wait(predicate, timeout: float = 60.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise TimeoutError(f"{what} not reached in {timeout} s")


def test_delete_queued_job_then_scene_idempotently(any_service, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    job = s.post_job(scene_id, {"floor": "wooden floor"}).json()
    r = s.client.delete(f"/scenes/{scene_id}")
    assert r.status_code == 409 and "cascade=true" in r.json()["detail"], r.text
    assert (s.data_dir / "scenes" / scene_id).is_dir()

    assert s.client.delete(f"/jobs/{job['id']}").status_code == 204
    assert s.client.get(f"/jobs/{job['id']}").status_code == 404
    assert _rows(s, "jobs", "id", job["id"]) == 0
    assert s.client.delete(f"/jobs/{job['id']}").status_code == 204  # a retry: same effect

    assert s.client.delete(f"/scenes/{scene_id}").status_code == 204
    assert s.client.get(f"/scenes/{scene_id}").status_code == 404
    assert _rows(s, "scenes", "id", scene_id) == 0
    assert not (s.data_dir / "scenes" / scene_id).exists()
    assert s.client.delete(f"/scenes/{scene_id}").status_code == 204
    assert s.client.delete(f"/scenes/{uuid.uuid4()}").status_code == 204


def test_cascade_deletes_finished_and_running_jobs(any_service, any_worker, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    any_worker()
    done = s.post_job(scene_id, {"floor": "wooden floor"}, iterations=3).json()
    s.wait_status(done["id"], ("succeeded",), timeout=120)
    result_dir = s.data_dir / "results" / done["id"]
    assert (result_dir / "scene.obj").is_file()

    running = s.post_job(scene_id, {"floor": "marble floor"}, iterations=2000).json()
    s.wait_status(running["id"], ("running",), timeout=120)

    r = s.client.delete(f"/scenes/{scene_id}", params={"cascade": "true"})
    assert r.status_code == 204, r.text
    for job_id in (done["id"], running["id"]):
        assert s.client.get(f"/jobs/{job_id}").status_code == 404
        assert _rows(s, "jobs", "id", job_id) == 0
    assert _rows(s, "scenes", "id", scene_id) == 0
    assert not result_dir.exists()
    assert not (s.data_dir / "scenes" / scene_id).exists()

    # The worker finds its job gone, stops it and leaves no files; it then runs the next job.
    scene2 = _scene(s, scannet_pair)
    nxt = s.post_job(scene2, {"floor": "stone floor"}, iterations=2).json()
    s.wait_status(nxt["id"], ("succeeded",), timeout=120)
    assert not list((s.data_dir / "results").glob(f"*{running['id']}*"))


def test_delete_running_job(any_service, any_worker, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    any_worker()
    job = s.post_job(scene_id, {"floor": "wooden floor"}, iterations=2000).json()
    s.wait_job(job["id"], lambda j: (j["progress"]["iteration"] or 0) >= 1, timeout=120)
    assert s.client.delete(f"/jobs/{job['id']}").status_code == 204
    assert _rows(s, "jobs", "id", job["id"]) == 0
    nxt = s.post_job(scene_id, {"floor": "stone floor"}, iterations=2).json()
    s.wait_status(nxt["id"], ("succeeded",), timeout=120)  # the worker stopped the deleted one
    assert not list((s.data_dir / "results").glob(f"*{job['id']}*"))
    assert s.client.delete(f"/scenes/{scene_id}", params={"cascade": "true"}).status_code == 204


def _study_uses(service, job_id: str) -> str:
    """A study whose asset is the job's result (as the study toolbox stores one)."""
    from server.core.db import utcnow

    study_id = str(uuid.uuid4())
    engine = sa.create_engine(service.db_url)
    try:
        with engine.begin() as conn:
            conn.execute(sa.text(
                "INSERT INTO studies (id, name, title, consent_text, group_size, "
                "groups_per_participant, catch_trials, exclusion_enabled, max_catch_failure_rate, "
                "draw_seq, created_at) VALUES (:id, :name, 't', 'c', 1, 1, 0, false, 0.5, 0, :now)"),
                {"id": study_id, "name": f"s-{study_id}", "now": utcnow()})
            conn.execute(sa.text("INSERT INTO study_assets (token, study_id, job_id) "
                                 "VALUES (:t, :s, :j)"),
                         {"t": uuid.uuid4().hex, "s": study_id, "j": job_id})
    finally:
        engine.dispose()
    return study_id


def test_a_job_a_study_shows_is_refused(any_service, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    job = s.post_job(scene_id, {"floor": "wooden floor"}).json()
    assert s.client.post(f"/jobs/{job['id']}/cancel").json()["status"] == "cancelled"
    _study_uses(s, job["id"])
    r = s.client.delete(f"/jobs/{job['id']}")
    assert r.status_code == 409 and "study" in r.json()["detail"], r.text
    r = s.client.delete(f"/scenes/{scene_id}", params={"cascade": "true"})
    assert r.status_code == 409 and "study" in r.json()["detail"], r.text
    # Nothing of the refused deletes happened.
    assert s.client.get(f"/jobs/{job['id']}").json()["status"] == "cancelled"
    assert s.client.get(f"/scenes/{scene_id}").status_code == 200
    assert (s.data_dir / "scenes" / scene_id).is_dir()


def test_result_ttl_sweep_in_the_worker(any_service, any_worker, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    keep = s.post_job(scene_id, {"floor": "wooden floor"}).json()
    s.client.post(f"/jobs/{keep['id']}/cancel")
    _study_uses(s, keep["id"])
    any_worker()
    job = s.post_job(scene_id, {"floor": "wooden floor"}, iterations=2).json()
    s.wait_status(job["id"], ("succeeded",), timeout=120)
    assert (s.data_dir / "results" / job["id"]).is_dir()
    # A second worker with a TTL of about a second sweeps it (and keeps the study's job).
    any_worker(LASST_RESULT_TTL_DAYS=str(1.0 / 86400))
    # The sweep commits the row's deletion, then removes the files: wait for both.
    results = s.data_dir / "results" / job["id"]
    _wait(lambda: _rows(s, "jobs", "id", job["id"]) == 0 and not results.exists(), 60,
          "the TTL sweep")
    assert not results.exists()
    assert _rows(s, "jobs", "id", keep["id"]) == 1
