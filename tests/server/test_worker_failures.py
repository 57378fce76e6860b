"""A worker SIGKILLed mid-job, and cancel of a running and of a queued job."""
from __future__ import annotations

import time

import pytest


@pytest.fixture(scope="module")
def scene_id(pg_service, scannet_pair):
    mesh, labels = scannet_pair
    r = pg_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _running(job: dict) -> bool:
    return job["status"] == "running" and (job["progress"]["iteration"] or 0) > 0


def test_sigkill_mid_job_then_new_worker_completes(pg_service, worker_factory, scene_id):
    r = pg_service.post_job(scene_id, {"floor": "marble floor"}, iterations=40)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    first = worker_factory()
    seen = pg_service.wait_job(job_id, _running, timeout=60)
    assert seen["status"] == "running"
    first.kill()
    time.sleep(0.5)
    assert pg_service.client.get(f"/jobs/{job_id}").json()["status"] == "running"

    worker_factory()  # its reaper finds the stale heartbeat and re-queues the job
    done = pg_service.wait_status(job_id, ("succeeded",), timeout=120)
    assert done["attempts"] == 2
    assert done["progress"]["iteration"] == 40
    results = pg_service.data_dir / "results"
    entries = sorted(p.name for p in results.iterdir() if job_id in p.name)
    assert entries == [job_id], entries  # exactly one result, no temp dir left
    assert sorted(p.name for p in (results / job_id).iterdir()) == [
        "after.png", "before.png", "report.json", "scene.glb", "scene.obj", "scene.ply"]
    assert pg_service.client.get(f"/jobs/{job_id}/result.obj").status_code == 200


def test_cancel_running_and_queued(pg_service, worker_factory, scene_id):
    worker_factory()
    r = pg_service.post_job(scene_id, {"wall": "brick wall"}, iterations=400)
    running_id = r.json()["id"]
    r = pg_service.post_job(scene_id, {"floor": "wooden floor"}, iterations=3)
    queued_id = r.json()["id"]
    pg_service.wait_job(running_id, _running, timeout=60)

    # The second job waits behind the first (one worker, prefetch 1): cancelled at once.
    r = pg_service.client.post(f"/jobs/{queued_id}/cancel")
    assert r.status_code == 202 and r.json()["status"] == "cancelled", r.text

    r = pg_service.client.post(f"/jobs/{running_id}/cancel")
    assert r.status_code == 202 and r.json()["cancel_requested"], r.text
    t0 = time.monotonic()
    job = pg_service.wait_status(running_id, ("cancelled",), timeout=30)
    assert time.monotonic() - t0 < 10
    assert job["progress"]["iteration"] < 400
    assert job["finished_at"] is not None
    assert not (pg_service.data_dir / "results" / running_id).exists()
    r = pg_service.client.get(f"/jobs/{running_id}/result.obj")
    assert r.status_code == 409 and "cancelled" in r.json()["detail"]
    # Cancelling again is harmless; the queued one never ran.
    assert pg_service.client.post(f"/jobs/{running_id}/cancel").json()["status"] == "cancelled"
    time.sleep(1.0)
    q = pg_service.client.get(f"/jobs/{queued_id}").json()
    assert q["status"] == "cancelled" and q["attempts"] == 0


def test_rerun_adopts_a_result_written_before_the_crash(pg_service, worker_factory, scene_id,
                                                        room, tiny_clip):
    """A worker killed after writing its result (the run's directory renamed into place, the
    GLB and PLY in it), before recording it: the next attempt finds the complete result and
    records it instead of computing another."""
    import sqlalchemy as sa

    from server.core.storage import EXPORT_FORMATS

    from lasst.clip import load_clip
    from lasst.pipeline import run_to_directory
    from lasst.settings import StylizeSettings

    r = pg_service.post_job(scene_id, {"floor": "wooden floor"}, iterations=3)
    job = r.json()
    # What the crashed attempt left: the job claimed and running, a stopped heartbeat, a stale
    # temp dir and the renamed, complete result.
    engine = sa.create_engine(pg_service.db_url)
    with engine.begin() as conn:
        conn.execute(sa.text(
            "UPDATE jobs SET status='running', attempts=1, worker='gone:1', "
            "heartbeat_at = now() - interval '1 hour' WHERE id = :id"), {"id": job["id"]})
    engine.dispose()
    results = pg_service.data_dir / "results"
    out = results / job["id"]
    (results / f".{job['id']}.tmp-crashed").mkdir(parents=True)
    settings = StylizeSettings.from_dict(job["settings"]).replace(device="cpu", threads=1)
    run_to_directory(room, job["prompts"], settings, load_clip(str(tiny_clip), "cpu"), out,
                     formats=EXPORT_FORMATS)
    stamp = (out / "report.json").stat().st_mtime_ns

    worker_factory()
    done = pg_service.wait_status(job["id"], ("succeeded",), timeout=60)
    assert done["attempts"] == 2
    assert done["progress"]["iteration"] == 3
    assert (out / "report.json").stat().st_mtime_ns == stamp  # adopted, not recomputed
    assert pg_service.client.get(f"/jobs/{job['id']}/result.glb").content[:4] == b"glTF"
    assert sorted(p.name for p in results.iterdir() if job["id"] in p.name) == [job["id"]]
