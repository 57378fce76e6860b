"""A textured scan through the real service (uvicorn on PostgreSQL + Redis, a Celery worker):
its job stores and serves the styled texture on the scan's UVs, the job page offers it, a
scan without UVs answers 404 for it; a 4096² atlas uploads under the default budgets."""
from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest

from lasst_server_testlib import FAST_OPTIONS, migrated_api, pg_url_for_schema, \
    worker_factory_for


@pytest.fixture(scope="module")
def service(pg_schema, redis_url, tiny_clip, tmp_path_factory):
    """The API with the default upload and decoded-size budgets."""
    with migrated_api(tmp_path_factory.mktemp("data"), tiny_clip, pg_url_for_schema(pg_schema),
                      redis_url, tmp_path_factory.mktemp("logs"),
                      LASST_MAX_JOB_MEMORY_MB="4096") as svc:
        yield svc


def _status_kb(pid: int, field: str) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/{pid}/status")


@pytest.mark.slow
def test_a_4096_atlas_uploads_with_the_default_budget(service, tmp_path):
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb

    room = make_scan_room(seed=3, step=1.0)
    image = np.random.default_rng(1).integers(0, 256, (4096, 4096, 3), dtype=np.uint8)
    glb = write_scan_glb(dataclasses.replace(room, image=image), tmp_path / "atlas.glb")
    before = _status_kb(service.pid, "VmRSS")
    r = service.client.post("/scenes", files={"mesh": ("atlas.glb", glb.read_bytes())},
                            timeout=300)
    assert r.status_code == 201, r.text
    peak = _status_kb(service.pid, "VmHWM") / 1024
    print(f"4096² atlas GLB ({glb.stat().st_size / 2**20:.0f} MiB) uploaded: API RSS before "
          f"{before / 1024:.0f} MiB, peak {peak:.0f} MiB")
    assert r.json()["num_vertices"] == len(room.vertices)
    assert peak < 1024, peak


def test_a_textured_job_serves_its_styled_texture(service, tmp_path):
    from PIL import Image

    from lasst.testing.synthetic_scans import write_scan_glb
    from lasst.testing.synthetic_textures import detailed_scan_room

    room = detailed_scan_room(seed=6, scale=2)
    glb = write_scan_glb(room, tmp_path / "scan.glb")
    labels = tmp_path / "labels.txt"
    np.savetxt(labels, room.labels, fmt="%d")
    scene = service.upload_scene(glb, labels, dataset="other", same_bytes=True)
    assert scene.status_code == 201, scene.text
    with worker_factory_for(service, tmp_path) as make_worker:
        make_worker()
        r = service.client.post("/jobs", json={
            "scene_id": scene.json()["id"], "prompts": {"floor": "a wooden floor"},
            "iterations": 2, "seed": 1, "options": dict(FAST_OPTIONS)})
        assert r.status_code == 202, r.text
        job = service.wait_status(r.json()["id"], ("succeeded",), timeout=300)
    got = service.client.get(f"/jobs/{job['id']}/texture.png")
    assert got.status_code == 200 and got.headers["content-type"] == "image/png"
    assert 'filename="styled_texture.png"' in got.headers["content-disposition"]
    image = np.asarray(Image.open(io.BytesIO(got.content)).convert("RGB"))
    assert image.shape == room.image.shape
    tile = 64 * 2
    outside = np.ones(image.shape[:2], bool)
    outside[:tile, :tile] = False
    assert np.array_equal(image[outside], room.image[outside])
    glb_r = service.client.get(f"/jobs/{job['id']}/texture.glb")
    assert glb_r.status_code == 200 and glb_r.content[:4] == b"glTF"
    assert f'filename="{job["id"]}-texture.glb"' in glb_r.headers["content-disposition"]
    obj = service.client.get(f"/jobs/{job['id']}/texture.obj")
    assert obj.status_code == 200 and "mtllib styled_texture.mtl" in obj.text
    page = service.client.get(f"/app/jobs/{job['id']}")
    assert page.status_code == 200 and f"/jobs/{job['id']}/texture.glb" in page.text


def test_a_scan_without_uvs_has_no_styled_texture(service, tmp_path):
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_ply

    room = make_scan_room(seed=7, step=1.0)
    ply = write_scan_ply(room, tmp_path / "plain.ply", textured=False)
    labels = tmp_path / "labels.txt"
    np.savetxt(labels, room.labels, fmt="%d")
    scene = service.upload_scene(ply, labels, dataset="other")
    assert scene.status_code == 201, scene.text
    with worker_factory_for(service, tmp_path) as make_worker:
        make_worker()
        r = service.client.post("/jobs", json={
            "scene_id": scene.json()["id"], "prompts": {"floor": "a wooden floor"},
            "iterations": 1, "seed": 1, "options": dict(FAST_OPTIONS)})
        job = service.wait_status(r.json()["id"], ("succeeded",), timeout=300)
    missing = service.client.get(f"/jobs/{job['id']}/texture.glb")
    assert missing.status_code == 404
    assert "no texture on UVs" in missing.json()["detail"]
    assert service.client.get(f"/jobs/{job['id']}/result.glb").status_code == 200
    page = service.client.get(f"/app/jobs/{job['id']}")
    assert page.status_code == 200 and "texture.glb" not in page.text
