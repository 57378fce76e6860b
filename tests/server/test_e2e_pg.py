"""End to end on PostgreSQL + Redis with a real Celery worker process."""
from __future__ import annotations

import numpy as np



def u8(colors) -> np.ndarray:
    return np.round(np.asarray(colors, dtype=np.float64) * 255).astype(np.int64)


def _check_obj(service, job_id: str, room, tmp_path, target_label: int) -> None:
    from lasst.scene import read_obj

    r = service.client.get(f"/jobs/{job_id}/result.obj")
    assert r.status_code == 200, r.text
    path = tmp_path / "result.obj"
    path.write_bytes(r.content)
    vertices, faces, colors = read_obj(path)
    assert len(vertices) == len(room.vertices)
    np.testing.assert_array_equal(faces, room.faces)
    np.testing.assert_allclose(vertices, room.vertices, atol=1e-5)
    others = room.labels != target_label
    np.testing.assert_array_equal(u8(colors[others]), u8(room.colors[others]))
    assert not np.array_equal(u8(colors[~others]), u8(room.colors[~others])), "target colours unchanged"


def test_end_to_end(pg_service, worker_factory, room, scannet_pair, tmp_path):
    mesh, labels = scannet_pair
    r = pg_service.upload_scene(mesh, labels, dataset="scannet")
    assert r.status_code == 201, r.text
    scene = r.json()
    assert scene["num_vertices"] == len(room.vertices)
    assert scene["num_faces"] == len(room.faces)
    cats = {c["name"]: c["vertices"] for c in scene["categories"]}
    assert cats["floor"] == int((room.labels == 2).sum())
    assert pg_service.client.get(f"/scenes/{scene['id']}").json()["id"] == scene["id"]
    assert any(s["id"] == scene["id"] for s in pg_service.client.get("/scenes").json()["items"])

    r = pg_service.post_job(scene["id"], {"floor": "wooden floor"}, iterations=6,
                            headers={"Idempotency-Key": "e2e-1"})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["status"] == "queued"
    assert job["settings"]["iterations"] == 6 and job["settings"]["sampling"] == "lasst"
    # A retry with the same key returns the same job; a different body under that key is refused.
    again = pg_service.post_job(scene["id"], {"floor": "wooden floor"}, iterations=6,
                                headers={"Idempotency-Key": "e2e-1"})
    assert again.status_code == 202 and again.json()["id"] == job["id"]
    other = pg_service.post_job(scene["id"], {"floor": "marble floor"}, iterations=6,
                                headers={"Idempotency-Key": "e2e-1"})
    assert other.status_code == 409, other.text

    worker_factory()
    done = pg_service.wait_status(job["id"], ("succeeded",), timeout=120)
    assert done["progress"]["iteration"] == 6
    assert done["progress"]["category_name"] == "floor"
    assert done["clip_score"] is not None
    assert done["timings"]["categories"][0]["optimize_s"] is not None
    assert done["attempts"] == 1
    _check_obj(pg_service, job["id"], room, tmp_path, target_label=2)
    for name, magic in (("before.png", b"\x89PNG"), ("after.png", b"\x89PNG")):
        r = pg_service.client.get(f"/jobs/{job['id']}/{name}")
        assert r.status_code == 200 and r.content.startswith(magic)
    report = pg_service.client.get(f"/jobs/{job['id']}/report.json").json()
    assert report["categories"][0]["name"] == "floor"

    listed = pg_service.client.get("/jobs", params={"status": "succeeded", "scene_id": scene["id"]}).json()
    assert [j["id"] for j in listed["items"]] == [job["id"]]
    assert pg_service.client.get("/jobs", params={"status": "running"}).json()["total"] == 0
    assert pg_service.count_rows("jobs") >= 1
