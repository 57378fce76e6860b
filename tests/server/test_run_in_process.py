"""The job's body (``server.jobs.run.execute_job``) called in this process, as Celery projects
test a task: the API (in process, on SQLite and the SQLite broker) queues a job, the body runs
it to its final status, the API serves its result; a second call of the body finds nothing to
claim."""
from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

TOKEN = "in-process-token"


@pytest.fixture()
def api(tmp_path, monkeypatch, tiny_clip):
    from server.core.db import dispose_engines
    from server.core.migrate import upgrade_database
    from server.core.settings import reset_settings_cache

    for name, value in {
        "LASST_DATA_DIR": str(tmp_path / "data"),
        "LASST_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.sqlite3'}",
        "LASST_BROKER_URL": f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}",
        "LASST_CLIP_MODEL": str(tiny_clip),
        "LASST_API_TOKEN": TOKEN,
        "LASST_DEVICE": "cpu",
        "LASST_THREADS": "1",
        "LASST_PROGRESS_INTERVAL_S": "0.2",
        "LASST_RECOVER_ON_STARTUP": "false",
        "HF_HUB_OFFLINE": "1",
        "TRANSFORMERS_OFFLINE": "1",
    }.items():
        monkeypatch.setenv(name, value)
    reset_settings_cache()
    dispose_engines()
    upgrade_database()
    from server.app import create_app

    with TestClient(create_app(), headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        yield client
    dispose_engines()
    reset_settings_cache()


def test_execute_job_runs_a_queued_job_to_its_result(api, scannet_pair):
    from server.jobs.run import execute_job

    mesh, labels = scannet_pair
    r = api.post("/scenes", data={"dataset": "scannet"}, files={
        "mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream"),
        "labels": (labels.name, labels.read_bytes(), "application/octet-stream")})
    assert r.status_code == 201, r.text
    r = api.post("/jobs", json={"scene_id": r.json()["id"], "prompts": {"floor": "wooden floor"},
                                "iterations": 3})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]

    assert execute_job(job_id, worker="test:1") == "succeeded"
    job = api.get(f"/jobs/{job_id}").json()
    assert job["status"] == "succeeded" and job["attempts"] == 1
    assert job["progress"]["iteration"] == 3 and job["progress"]["category_name"] == "floor"
    assert job["clip_score"] is not None
    assert api.get(f"/jobs/{job_id}/result.obj").content.startswith(b"# lasst OBJ: 1514 vertices")
    losses = api.get(f"/jobs/{job_id}/losses").json()
    assert losses["categories"][0]["iterations"][-1] == 3
    # A second delivery of the same message finds a finished job: nothing runs again.
    assert execute_job(job_id, worker="test:2") == "skipped"
    assert api.get(f"/jobs/{job_id}").json()["attempts"] == 1


def test_execute_job_records_a_bad_row_as_failed(api, scannet_pair):
    from sqlalchemy import update

    from server.core.db import session_scope
    from server.core.models import Job
    from server.jobs.run import execute_job

    mesh, labels = scannet_pair
    scene = api.post("/scenes", data={"dataset": "scannet"}, files={
        "mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream"),
        "labels": (labels.name, labels.read_bytes(), "application/octet-stream")}).json()
    job_id = api.post("/jobs", json={"scene_id": scene["id"], "prompts": {"floor": "wooden"},
                                     "iterations": 3}).json()["id"]
    with session_scope() as session:
        session.execute(update(Job).where(Job.id == job_id).values(
            settings={"iterations": 3, "mask": "nonsense"}))
        session.commit()
    assert execute_job(job_id, worker="test:1") == "failed"
    job = api.get(f"/jobs/{job_id}").json()
    assert job["status"] == "failed" and "mask" in job["error"]
