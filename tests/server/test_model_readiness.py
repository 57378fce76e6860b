"""Model readiness on PostgreSQL and SQLite with real workers: each worker's heartbeat says which
CLIP model it loaded or why it could not, ``/healthz`` shows it, ``POST /jobs`` answers 503 when
no live worker has the model, and a job's error names ``LASST_CLIP_MODEL``, not a CLI flag."""
from __future__ import annotations

from lasst_server_testlib import wait_health

MISSING = "openai/clip-vit-base-patch32"


def _scene(service, scannet_pair) -> str:
    mesh, labels = scannet_pair
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _mentions_how_to_provide(text: str) -> None:
    assert MISSING in text, text
    assert "LASST_CLIP_MODEL" in text and "HF_HOME" in text and "local directory" in text, text
    assert "--clip" not in text, text


def test_a_worker_without_its_model(any_service, any_worker, scannet_pair, tmp_path):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    # No live worker yet: the job waits in the queue (202).
    waiting = s.post_job(scene_id, {"floor": "wooden floor"})
    assert waiting.status_code == 202, waiting.text
    empty_cache = tmp_path / "hf-home"
    empty_cache.mkdir()
    bad = any_worker(LASST_CLIP_MODEL=MISSING, HF_HOME=str(empty_cache))

    health = wait_health(s, lambda h: any(w["model_status"] == "failed" for w in h["workers"]))
    assert health["status"] == "degraded"
    assert s.client.get("/healthz").status_code == 503
    [worker] = [w for w in health["workers"] if w["model_status"] == "failed"]
    assert worker["clip_model"] == MISSING
    _mentions_how_to_provide(worker["model_error"])
    assert not health["model"]["ok"]

    # The queued job reached the worker before the readiness check could refuse it: its error
    # tells the operator what to set.
    job = s.wait_status(waiting.json()["id"], ("failed",), timeout=90)
    _mentions_how_to_provide(job["error"])

    jobs = s.count_rows("jobs")
    r = s.post_job(scene_id, {"floor": "wooden floor"})
    assert r.status_code == 503, r.text
    _mentions_how_to_provide(r.json()["detail"])
    assert s.count_rows("jobs") == jobs

    # A worker that stops removes its heartbeat: jobs are accepted (and wait) again.
    bad.stop()
    wait_health(s, lambda h: not h["workers"], timeout=30)
    r = s.post_job(scene_id, {"floor": "wooden floor"})
    assert r.status_code == 202, r.text
    assert s.client.post(f"/jobs/{r.json()['id']}/cancel").json()["status"] == "cancelled"


def test_a_worker_with_its_model(any_service, any_worker, scannet_pair, tiny_clip):
    s = any_service
    any_worker()
    health = wait_health(s, lambda h: any(w["model_status"] == "loaded" for w in h["workers"]))
    assert health["status"] == "ok" and health["model"]["ok"]
    assert str(tiny_clip) in health["model"]["detail"]
    scene_id = _scene(s, scannet_pair)
    r = s.post_job(scene_id, {"floor": "wooden floor"}, iterations=2)
    assert r.status_code == 202, r.text
    s.wait_status(r.json()["id"], ("succeeded",), timeout=120)
