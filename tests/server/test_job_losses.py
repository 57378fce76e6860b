"""A job's loss curve and phase through the API, with a real worker: ``GET /jobs/{id}/losses``
has every iteration of each category with its three terms and their total, the job shows its
phase, and an unknown job is a 404."""
from __future__ import annotations

import math

TERMS = ("semantic", "forbidden", "regularization", "total")


def _scene(service, scannet_pair) -> str:
    mesh, labels = scannet_pair
    r = service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_losses_of_a_finished_two_category_job(any_service, any_worker, scannet_pair):
    s = any_service
    scene_id = _scene(s, scannet_pair)
    r = s.post_job(scene_id, {"floor": "wooden floor", "wall": "brick wall"}, iterations=5)
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["phase"] is None
    # queued: the job exists, no curve yet
    assert s.client.get(f"/jobs/{job['id']}/losses").json() == {"categories": []}
    any_worker()
    done = s.wait_status(job["id"], ("succeeded",), timeout=120)
    # the run's last phase ends with it: a finished job is "done", not "exporting"
    assert done["phase"] == "done", done
    r = s.client.get(f"/jobs/{job['id']}/losses")
    assert r.status_code == 200, r.text
    assert r.headers["cache-control"] == "no-store"
    cats = r.json()["categories"]
    assert [c["name"] for c in cats] == ["floor", "wall"]
    report = s.client.get(f"/jobs/{job['id']}/report.json").json()
    for cat, rep in zip(cats, report["categories"]):
        assert cat["iterations"] == [1, 2, 3, 4, 5], cat
        for term in TERMS:
            assert len(cat[term]) == 5, (term, cat)
            assert all(isinstance(v, float) and math.isfinite(v) for v in cat[term]), cat
        # the total is the sum of the terms, iteration by iteration
        for i in range(5):
            parts = cat["semantic"][i] + cat["forbidden"][i] + cat["regularization"][i]
            assert abs(parts - cat["total"][i]) < 1e-4, (i, cat)
        # the curve's last point is the report's final loss
        assert abs(cat["total"][-1] - rep["final_losses"]["total"]) < 1e-5
        assert abs(cat["semantic"][-1] - rep["final_losses"]["semantic"]) < 1e-5
    # the forbidden prompts are on by default: a non-zero term
    assert any(v != 0 for v in cats[0]["forbidden"])


def test_losses_of_an_unknown_job(any_service):
    r = any_service.client.get("/jobs/00000000-0000-0000-0000-000000000000/losses")
    assert r.status_code == 404, r.text
    assert "detail" in r.json()


def test_deleting_a_job_deletes_its_curve(pg_service, worker_factory, scannet_pair):
    s = pg_service
    scene_id = _scene(s, scannet_pair)
    job = s.post_job(scene_id, {"floor": "wooden floor"}, iterations=3).json()
    worker_factory()
    s.wait_status(job["id"], ("succeeded",), timeout=120)
    assert s.count_rows("job_losses") >= 1
    before = s.count_rows("job_losses")
    assert s.client.delete(f"/jobs/{job['id']}").status_code == 204
    assert s.count_rows("job_losses") == before - 1
    assert s.client.get(f"/jobs/{job['id']}/losses").status_code == 404
