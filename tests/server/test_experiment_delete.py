"""``DELETE /experiments/{id}`` on PostgreSQL and SQLite: the experiment goes with the jobs it
created, rows and files; a job another experiment also holds passes to it; a study that shows
one of its jobs refuses the delete (409 naming the study) and nothing changes; a job of an
experiment answers 409 naming the experiment; the retention sweep expires experiments."""
from __future__ import annotations

import time
import uuid

import sqlalchemy as sa

from lasst_server_testlib import FAST_OPTIONS

VARIANTS = {"base": {}, "rgb": {"regularization": "rgb"}}


def _scene(service, scannet_pair) -> str:
    mesh, labels = scannet_pair
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _experiment(service, scene_id: str, name: str, iterations: int = 2) -> dict:
    r = service.client.post("/experiments", json={
        "name": name, "iterations": iterations, "seeds": [0], "variants": VARIANTS,
        "options": dict(FAST_OPTIONS),
        "runs": [{"scene_id": scene_id, "prompts": {"floor": "wooden floor"}}]})
    assert r.status_code == 202, r.text
    return r.json()


def _count(service, sql: str, **params) -> int:
    engine = sa.create_engine(service.db_url)
    try:
        with engine.connect() as conn:
            return int(conn.execute(sa.text(sql), params).scalar())
    finally:
        engine.dispose()


def _left(service, experiment_id: str, job_ids: list[str]) -> dict[str, int]:
    """Rows of the experiment and its jobs still stored."""
    marks = ", ".join(f":j{i}" for i in range(len(job_ids)))
    jobs = {f"j{i}": j for i, j in enumerate(job_ids)}
    return {
        "experiments": _count(service, "SELECT count(*) FROM experiments WHERE id = :e",
                              e=experiment_id),
        "experiment_jobs": _count(service, "SELECT count(*) FROM experiment_jobs WHERE "
                                  "experiment_id = :e", e=experiment_id),
        "jobs": _count(service, f"SELECT count(*) FROM jobs WHERE id IN ({marks})", **jobs),
    }


def _study_shows(service, job_id: str, name: str) -> str:
    """A study whose asset is the job's result (as the study room stores one)."""
    from server.core.db import utcnow

    study_id = str(uuid.uuid4())
    engine = sa.create_engine(service.db_url)
    try:
        with engine.begin() as conn:
            conn.execute(sa.text(
                "INSERT INTO studies (id, name, title, consent_text, group_size, "
                "groups_per_participant, catch_trials, exclusion_enabled, max_catch_failure_rate, "
                "draw_seq, created_at) VALUES (:id, :name, 't', 'c', 1, 1, 0, false, 0.5, 0, :now)"),
                {"id": study_id, "name": name, "now": utcnow()})
            conn.execute(sa.text("INSERT INTO study_assets (token, study_id, job_id) "
                                 "VALUES (:t, :s, :j)"),
                         {"t": uuid.uuid4().hex, "s": study_id, "j": job_id})
    finally:
        engine.dispose()
    return study_id


def _drop_study(service, study_id: str) -> None:
    engine = sa.create_engine(service.db_url)
    try:
        with engine.begin() as conn:
            conn.execute(sa.text("DELETE FROM study_assets WHERE study_id = :s"), {"s": study_id})
            conn.execute(sa.text("DELETE FROM studies WHERE id = :s"), {"s": study_id})
    finally:
        engine.dispose()


def test_delete_a_queued_experiment_and_who_holds_a_job(any_service, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    exp = _experiment(s, scene_id, f"queued {uuid.uuid4().hex[:6]}")
    job_ids = sorted({c["job_id"] for c in exp["cells"]})
    assert len(job_ids) == 2

    # A job of an experiment names the experiment, not a study.
    r = s.client.delete(f"/jobs/{job_ids[0]}")
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert f"experiment '{exp['name']}' ({exp['id']})" in detail and "study" not in detail, detail

    r = s.client.delete(f"/scenes/{scene_id}", params={"cascade": "true"})
    assert r.status_code == 409 and f"experiment '{exp['name']}'" in r.json()["detail"], r.text

    # A study showing one of its jobs refuses the delete, naming the study; nothing changes.
    study_id = _study_shows(s, job_ids[1], "the holding study")
    r = s.client.delete(f"/experiments/{exp['id']}")
    assert r.status_code == 409, r.text
    assert f"study 'the holding study' ({study_id})" in r.json()["detail"], r.text
    assert _left(s, exp["id"], job_ids) == {"experiments": 1, "experiment_jobs": 2, "jobs": 2}
    assert s.client.get(f"/experiments/{exp['id']}").json()["counts"]["queued"] == 2
    _drop_study(s, study_id)

    r = s.client.delete(f"/experiments/{exp['id']}")
    assert r.status_code == 204, r.text
    assert s.client.get(f"/experiments/{exp['id']}").status_code == 404
    for job_id in job_ids:
        assert s.client.get(f"/jobs/{job_id}").status_code == 404
    assert _left(s, exp["id"], job_ids) == {"experiments": 0, "experiment_jobs": 0, "jobs": 0}
    assert s.client.delete(f"/experiments/{exp['id']}").status_code == 204   # a retry
    assert s.client.delete(f"/experiments/{uuid.uuid4()}").status_code == 204
    assert s.client.delete("/experiments/..").status_code in (404, 422)
    assert s.client.get("/jobs").status_code == 200
    assert s.client.get("/experiments").status_code == 200
    assert s.client.delete(f"/scenes/{scene_id}").status_code == 204


def test_delete_finished_experiments_files_and_hand_over(any_service, any_worker, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    any_worker()
    first = _experiment(s, scene_id, "first")
    job_ids = sorted({c["job_id"] for c in first["cells"]})
    for job_id in job_ids:
        s.wait_status(job_id, ("succeeded",), timeout=180)
        assert (s.data_dir / "results" / job_id / "scene.obj").is_file()
    second = _experiment(s, scene_id, "second")          # the same cells: reused
    assert second["reused"] == 2 and {c["job_id"] for c in second["cells"]} == set(job_ids)

    # The first goes; its jobs stay with the second, which holds them too.
    assert s.client.delete(f"/experiments/{first['id']}").status_code == 204
    assert _left(s, first["id"], job_ids) == {"experiments": 0, "experiment_jobs": 0, "jobs": 2}
    view = s.client.get(f"/experiments/{second['id']}").json()
    assert view["reused"] == 0 and view["counts"]["succeeded"] == 2
    r = s.client.delete(f"/jobs/{job_ids[0]}")
    assert r.status_code == 409 and "experiment 'second'" in r.json()["detail"], r.text

    # The second goes with them, rows and files.
    assert s.client.delete(f"/experiments/{second['id']}").status_code == 204
    assert _left(s, second["id"], job_ids) == {"experiments": 0, "experiment_jobs": 0, "jobs": 0}
    for job_id in job_ids:
        assert not list((s.data_dir / "results").glob(f"*{job_id}*")), job_id
    assert s.client.get("/jobs").status_code == 200

    # A running experiment: its jobs stop and go; the worker goes on with the next job.
    running = _experiment(s, scene_id, "running", iterations=2000)
    run_ids = sorted({c["job_id"] for c in running["cells"]})
    deadline = time.monotonic() + 120
    while not s.client.get(f"/experiments/{running['id']}").json()["counts"]["running"]:
        assert time.monotonic() < deadline, "no job of the experiment started"
        time.sleep(0.2)
    assert s.client.delete(f"/experiments/{running['id']}").status_code == 204
    assert _left(s, running["id"], run_ids) == {"experiments": 0, "experiment_jobs": 0, "jobs": 0}
    nxt = s.post_job(scene_id, {"floor": "stone floor"}, iterations=2).json()
    s.wait_status(nxt["id"], ("succeeded",), timeout=180)
    for job_id in run_ids:
        assert not list((s.data_dir / "results").glob(f"*{job_id}*")), job_id
    assert s.client.delete(f"/scenes/{scene_id}", params={"cascade": "true"}).status_code == 204


def test_the_retention_sweep_expires_experiments(any_service, any_worker, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    gone = _experiment(s, scene_id, "to expire")
    kept = _experiment(s, scene_id, "shown by a study", iterations=3)
    for exp in (gone, kept):
        assert s.client.post(f"/experiments/{exp['id']}/cancel").status_code == 202
    gone_jobs = sorted({c["job_id"] for c in gone["cells"]})
    kept_jobs = sorted({c["job_id"] for c in kept["cells"]})
    _study_shows(s, kept_jobs[0], "keeps it")
    time.sleep(1.5)
    any_worker(LASST_RESULT_TTL_DAYS=str(1.0 / 86400))
    deadline = time.monotonic() + 60
    while _left(s, gone["id"], gone_jobs)["experiments"] and time.monotonic() < deadline:
        time.sleep(0.3)
    assert _left(s, gone["id"], gone_jobs) == {"experiments": 0, "experiment_jobs": 0, "jobs": 0}
    time.sleep(2)                                        # two more sweeps
    assert _left(s, kept["id"], kept_jobs) == {"experiments": 1, "experiment_jobs": 2, "jobs": 2}
    assert s.client.get("/jobs").status_code == 200
