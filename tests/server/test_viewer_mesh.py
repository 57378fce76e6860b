"""``GET /scenes/{id}/mesh.glb`` and the labels in ``GET /jobs/{id}/result.glb``, on the real
service (uvicorn on PostgreSQL + Redis, a Celery worker process).

The rooms: a ScanNet-style pair (z-up PLY, labels file) and a phone-scan-like GLB (y-up,
textured, parts under node transforms, predicted labels; single-sided walls, open furniture, a
picture close to a wall, noise).
"""
from __future__ import annotations

import gzip

import numpy as np
import pytest

from lasst_server_testlib import FAST_OPTIONS


def _attribute(data: bytes, name: str) -> np.ndarray:
    """One vertex attribute of the GLB's first primitive, read with the writer's own layout
    rules only (accessor -> buffer view -> bytes)."""
    from lasst.scene.export import parse_glb

    doc, binary = parse_glb(data)
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"][name]]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5126: "<f4", 5123: "<u2"}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    raw = np.frombuffer(binary, dtype, acc["count"] * width, view["byteOffset"])
    return raw.reshape(acc["count"], width) if width > 1 else raw


def _world_vertices(data: bytes) -> np.ndarray:
    """The vertices where an engine puts them (trimesh applies the node's matrix)."""
    import trimesh

    mesh = trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", force="mesh",
                        process=False)
    return np.asarray(mesh.vertices)


@pytest.fixture(scope="module")
def phone_scan(tmp_path_factory):
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb

    room = make_scan_room(seed=6, step=0.25, noise=0.004)
    return room, write_scan_glb(room, tmp_path_factory.mktemp("scan") / "scan.glb", up="+y")


def test_scene_mesh_glb_is_upright_with_colours_and_labels(pg_service, scannet_pair, phone_scan):
    from lasst.scene import load_scene
    from lasst.scene.export import Y_UP_FROM_SCENE
    from lasst.scene.textured import srgb_to_linear

    mesh, labels = scannet_pair
    _, scan = phone_scan
    uploads = {
        "scannet": (pg_service.upload_scene(mesh, labels), load_scene(mesh, labels=labels)),
        "scan": (pg_service.client.post(
            "/scenes", files={"mesh": (scan.name, scan.read_bytes(), "model/gltf-binary")},
            data={"labels": "auto"}), None),
    }
    for kind, (r, source) in uploads.items():
        assert r.status_code == 201, r.text
        scene = r.json()
        if source is None:
            predicted = pg_service.data_dir / "scenes" / scene["id"] / "mesh.txt"
            source = load_scene(scan, labels=predicted)
        cache = pg_service.data_dir / "scenes" / scene["id"] / "viewer.glb.gz"
        assert not cache.exists()
        plain = pg_service.client.get(f"/scenes/{scene['id']}/mesh.glb",
                                      headers={"Accept-Encoding": "identity"})
        assert plain.status_code == 200, plain.text
        assert plain.headers["content-type"] == "model/gltf-binary"
        assert "content-encoding" not in plain.headers
        assert cache.is_file()
        built = cache.stat().st_mtime_ns
        zipped = pg_service.client.get(f"/scenes/{scene['id']}/mesh.glb",
                                       headers={"Accept-Encoding": "gzip"})
        assert zipped.headers["content-encoding"] == "gzip"
        assert int(zipped.headers["content-length"]) < len(plain.content)
        assert zipped.content == plain.content               # httpx inflates it
        assert cache.stat().st_mtime_ns == built             # served from the cache
        assert gzip.decompress(cache.read_bytes()) == plain.content
        data = plain.content
        # Upright in glTF's y-up world, whichever way the file was stored, vertex for vertex.
        world = _world_vertices(data)
        assert len(world) == scene["num_vertices"] == source.n_vertices
        assert np.abs(world - source.vertices @ Y_UP_FROM_SCENE.T).max() < 1e-4, kind
        floor = source.labels == 2
        assert floor.sum() > 50, kind
        height = np.ptp(world[:, 1])
        assert height > 1.5, kind
        assert np.percentile(world[floor, 1], 95) - world[:, 1].min() < 0.1 * height, kind
        colours = _attribute(data, "COLOR_0")
        assert np.abs(colours[:, :3] / 65535.0 - srgb_to_linear(source.colors)).max() < 1e-4
        got = _attribute(data, "_LABEL")
        assert np.array_equal(got.astype(np.int64), source.labels), kind
        assert {2, 1} <= set(np.unique(got).astype(int).tolist())


def test_scene_mesh_glb_errors_are_sentences(pg_service, scannet_pair):
    import httpx

    missing = pg_service.client.get("/scenes/00000000-0000-0000-0000-000000000000/mesh.glb")
    assert missing.status_code == 404
    assert missing.json()["detail"].startswith("scene ")
    mesh, labels = scannet_pair
    scene = pg_service.upload_scene(mesh, labels).json()
    anonymous = httpx.get(f"{pg_service.base_url}/scenes/{scene['id']}/mesh.glb")
    assert anonymous.status_code == 401
    # A scene whose mesh vanished from storage: 410 with a sentence, and nothing cached.
    stored = pg_service.data_dir / "scenes" / scene["id"]
    for f in stored.glob("*.ply"):
        f.unlink()
    gone = pg_service.client.get(f"/scenes/{scene['id']}/mesh.glb")
    assert gone.status_code == 410, gone.text
    assert "missing from storage" in gone.json()["detail"]
    assert not (stored / "viewer.glb.gz").exists()


def test_result_glb_has_the_scenes_geometry_labels_and_the_results_colours(
        pg_service, worker_factory, scannet_pair):
    from lasst.scene import read_obj_colors
    from lasst.scene.textured import srgb_to_linear

    mesh, labels = scannet_pair
    scene = pg_service.upload_scene(mesh, labels).json()
    worker_factory()
    long = pg_service.post_job(scene["id"], {"wall": "red brick"}, iterations=400).json()
    pg_service.wait_job(long["id"], lambda j: j["status"] == "running", timeout=60)
    early = pg_service.client.get(f"/jobs/{long['id']}/result.glb")
    assert early.status_code == 409 and "running" in early.json()["detail"]
    pg_service.client.post(f"/jobs/{long['id']}/cancel")
    job = pg_service.post_job(scene["id"], {"floor": "a wooden floor"}, iterations=3).json()
    pg_service.wait_status(job["id"], ("succeeded",), timeout=240)

    original = pg_service.client.get(f"/scenes/{scene['id']}/mesh.glb").content
    stored = pg_service.data_dir / "results" / job["id"] / "scene.glb"
    plain = pg_service.client.get(f"/jobs/{job['id']}/result.glb",
                                  headers={"Accept-Encoding": "identity"})
    assert plain.status_code == 200 and "content-encoding" not in plain.headers
    assert plain.content == stored.read_bytes() and not stored.with_suffix(".glb.gz").exists()
    result = pg_service.client.get(f"/jobs/{job['id']}/result.glb",
                                   headers={"Accept-Encoding": "gzip, br"})
    assert result.status_code == 200 and result.headers["content-type"] == "model/gltf-binary"
    assert result.headers["content-encoding"] == "gzip"
    assert "accept-encoding" in result.headers["vary"].lower()
    assert int(result.headers["content-length"]) < 0.8 * len(plain.content)
    assert result.content == plain.content                # httpx inflates it
    assert f'{job["id"]}-result.glb' in result.headers["content-disposition"]
    assert stored.with_suffix(".glb.gz").is_file()          # cached beside the file
    # The job page shows them side by side: the same world geometry and labels.
    assert np.abs(_world_vertices(result.content) - _world_vertices(original)).max() < 1e-5
    assert np.array_equal(_attribute(result.content, "_LABEL"), _attribute(original, "_LABEL"))
    colours = read_obj_colors(pg_service.data_dir / "results" / job["id"] / "scene.obj")
    got = _attribute(result.content, "COLOR_0")[:, :3] / 65535.0
    assert np.abs(got - srgb_to_linear(np.clip(colours, 0, 1))).max() < 1e-4
    assert not np.allclose(got, _attribute(original, "COLOR_0")[:, :3] / 65535.0, atol=1e-3)


@pytest.mark.parametrize("header,gzip_ok", [
    ("gzip", True), ("gzip, deflate, br", True), ("br, gzip;q=0.5", True), ("*", True),
    ("gzip;q=0", False), ("gzip; q=0", False), ("identity", False), ("", False),
    ("gzip;q=x", False), ("x-gzip", False),
])
def test_accept_encoding_is_read_as_http_says(header, gzip_ok):
    from server.core.viewer_mesh import accepts_gzip

    assert accepts_gzip(header) is gzip_ok
