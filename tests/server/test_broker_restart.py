"""Queued jobs whose messages a broker restart lost (Redis without persistence) are sent again
by the workers' periodic recovery, and each runs exactly once."""
from __future__ import annotations

import time

import redis


def test_queued_jobs_survive_a_broker_that_lost_its_messages(pg_service, worker_factory,
                                                            scannet_pair):
    s = pg_service
    mesh, labels = scannet_pair
    scene = s.upload_scene(mesh, labels).json()["id"]
    ids = []
    for seed in range(3):
        r = s.post_job(scene, {"floor": "wooden floor"}, iterations=2, seed=seed)
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    # The broker restarts empty: every message of the three queued jobs is gone.
    redis.Redis.from_url(s.env["LASST_BROKER_URL"]).flushdb()
    w = worker_factory(LASST_QUEUED_RESEND_S="2")
    t0 = time.monotonic()
    for job_id in ids:
        job = s.wait_status(job_id, ("succeeded",), timeout=120)
        assert job["attempts"] == 1, job
    took = time.monotonic() - t0
    # A second pass of the recovery finds nothing to send; no job runs twice.
    time.sleep(3)
    for job_id in ids:
        job = s.client.get(f"/jobs/{job_id}").json()
        assert job["status"] == "succeeded" and job["attempts"] == 1, job
    log = w.log_path.read_text()
    for job_id in ids:
        assert log.count(f"job {job_id}: attempt 1 started") == 1, log[-2000:]
        assert f"job {job_id}: attempt 2" not in log
    assert took < 120
