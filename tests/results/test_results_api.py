"""``POST /scenes/{id}/results`` on a real ScanNet scan with results written by other code: a
remeshed vertex-coloured PLY, a UV-textured GLB of other topology and an OBJ + MTL + JPG are
stored; another room, a mirrored copy and one at x100 scale are refused with the distance
measured and nothing stored; deletes follow the scenes' cascade rules."""
from __future__ import annotations

import re

import pytest
import sqlalchemy as sa

from results_fixtures import SCANNET, SCANNET_LABELS, upload_form


def _count(results_env, table: str) -> int:
    engine = sa.create_engine(results_env["url"])
    try:
        with engine.connect() as c:
            return int(c.execute(sa.text(f"SELECT count(*) FROM {table}")).scalar())
    finally:
        engine.dispose()


def _stored_dirs(results_env) -> list:
    root = results_env["data_dir"] / "method_results"
    return sorted(p.name for p in root.iterdir()) if root.is_dir() else []


@pytest.fixture
def scene_id(fresh, client, scans):
    mesh, labels = scans / SCANNET, scans / SCANNET_LABELS
    r = client.post("/scenes", data={"dataset": "scannet", "name": "scene0470_00"},
                    files=[("mesh", (mesh.name, mesh.read_bytes())),
                           ("labels", (labels.name, labels.read_bytes()))])
    assert r.status_code in (200, 201), r.text
    return r.json()["id"]


def test_three_kinds_made_elsewhere_are_stored(client, scene_id, written, results_env):
    from lasst.scene.blind import TEXTURE_SIZE, ParticipantMesh

    kinds = {"remeshed_ply": ("remesh", "vertex"), "textured_glb": ("texpaint", "texture"),
             "obj_mtl_jpg": ("text2mesh", "texture")}
    stored = {}
    for kind, (method, colour) in kinds.items():
        data, files = upload_form(written[kind], method, notes="run on another machine")
        r = client.post(f"/scenes/{scene_id}/results", data=data, files=files)
        assert r.status_code == 201, (kind, r.text)
        body = r.json()
        assert body["method"] == method and body["colour_kind"] == colour, body
        assert body["prompts"] == {"floor": "wooden floor"}
        assert body["distance"] <= body["tolerance"], body
        stored[kind] = body
    # Other topology than the scene's 67,465 vertices, each.
    assert len({b["num_vertices"] for b in stored.values()} | {67465}) == 4
    obj = stored["obj_mtl_jpg"]
    assert obj["files"] == ["mesh.obj", "scene0470_styled.mtl", "scene0470_styled_albedo.jpg"]
    listed = client.get(f"/scenes/{scene_id}/results").json()
    assert [i["id"] for i in listed["items"]] == [b["id"] for b in stored.values()]
    assert client.get(f"/scenes/{scene_id}/results?method=texpaint").json()["total"] == 1
    one = client.get(f"/results/{obj['id']}").json()
    assert one == obj
    # The mesh a study shows: in the scene's frame, its texture resampled to the one size.
    key = results_env["data_dir"] / "method_results" / stored["textured_glb"]["id"]
    mesh = ParticipantMesh.load(key / "participant.npz")
    assert mesh.texture.shape == (TEXTURE_SIZE, TEXTURE_SIZE, 3)
    # The same upload again is the same result: nothing new is stored.
    data, files = upload_form(written["remeshed_ply"], "remesh", notes="run on another machine")
    again = client.post(f"/scenes/{scene_id}/results", data=data, files=files)
    assert again.status_code == 200 and again.json()["id"] == stored["remeshed_ply"]["id"]
    assert _count(results_env, "method_results") == 3


def test_another_room_a_mirror_and_a_unit_scale_are_refused(client, scene_id, written,
                                                          results_env):
    before_rows = _count(results_env, "method_results")
    before_dirs = _stored_dirs(results_env)
    causes = {"other_room": "another room", "mirrored": "mirrored along x",
              "scaled_100": "scaled by 0.01"}
    for kind, cause in causes.items():
        data, files = upload_form(written[kind], "baseline")
        r = client.post(f"/scenes/{scene_id}/results", data=data, files=files)
        assert r.status_code == 422, (kind, r.text)
        detail = r.json()["detail"]
        assert "not this scene's room" in detail and "tolerance of" in detail, detail
        assert re.search(r"within \d[\d.]* \(\d+(\.\d)? % of the scene.s diagonal\)",
                         detail), detail
        assert cause in detail, (kind, detail)
    assert _count(results_env, "method_results") == before_rows
    assert _stored_dirs(results_env) == before_dirs


def test_bad_uploads_say_why(client, scene_id, written):
    data, files = upload_form(written["remeshed_ply"], "lasst")
    r = client.post(f"/scenes/{scene_id}/results", data=data, files=files)
    assert r.status_code == 422 and "lasst's own" in r.json()["detail"]
    data, files = upload_form(written["remeshed_ply"], "remesh", prompts={"spaceship": "x"})
    r = client.post(f"/scenes/{scene_id}/results", data=data, files=files)
    assert r.status_code == 422 and "spaceship" in r.json()["detail"]
    data, files = upload_form(written["obj_mtl_jpg"][:1], "text2mesh")   # no MTL, no image
    r = client.post(f"/scenes/{scene_id}/results", data=data, files=files)
    assert r.status_code == 422, r.text
    r = client.post("/scenes/no-such-scene/results", data=data, files=files)
    assert r.status_code == 404


def test_deletes_follow_the_cascade_rules(client, scene_id, written, results_env):
    data, files = upload_form(written["remeshed_ply"], "decimate")
    result = client.post(f"/scenes/{scene_id}/results", data=data, files=files).json()
    path = results_env["data_dir"] / "method_results" / result["id"]
    assert path.is_dir()
    r = client.delete(f"/scenes/{scene_id}")
    assert r.status_code == 409 and "uploaded result" in r.json()["detail"], r.text
    assert client.delete(f"/results/{result['id']}").status_code == 204
    assert not path.exists() and client.get(f"/results/{result['id']}").status_code == 404
    assert client.delete(f"/results/{result['id']}").status_code == 204      # a retry
    # With cascade, the scene's results go with it.
    data, files = upload_form(written["remeshed_ply"], "decimate2")
    second = client.post(f"/scenes/{scene_id}/results", data=data, files=files).json()
    assert client.delete(f"/scenes/{scene_id}?cascade=true").status_code == 204
    assert client.get(f"/results/{second['id']}").status_code == 404
    assert not (results_env["data_dir"] / "method_results" / second["id"]).exists()


def test_methods_of_a_scene_include_lasst_jobs_and_the_viewer_glb(client, scene_id, written,
                                                                 results_env):
    import gzip
    import uuid

    from lasst.scene.export import parse_glb
    from server.core.db import get_sessionmaker, utcnow
    from server.core.models import Job

    for kind, method in (("remeshed_ply", "remesh"), ("textured_glb", "texpaint")):
        data, files = upload_form(written[kind], method)
        assert client.post(f"/scenes/{scene_id}/results", data=data,
                           files=files).status_code in (200, 201)
    session = get_sessionmaker()()
    job_id = str(uuid.uuid4())
    session.add(Job(id=job_id, scene_id=scene_id, prompts={"floor": "wooden floor"},
                    forbidden=[], settings={}, status="succeeded", created_at=utcnow()))
    session.commit()
    session.close()
    methods = client.get(f"/scenes/{scene_id}/methods").json()["methods"]
    assert [(m["method"], m["kind"], m["results"]) for m in methods] == [
        ("lasst", "lasst", 1), ("remesh", "uploaded", 1), ("texpaint", "uploaded", 1)]
    assert methods[0]["contexts"][0] == {"prompts": {"floor": "wooden floor"}, "results": 1,
                                         "ids": [job_id]}
    result = client.get(f"/scenes/{scene_id}/results?method=texpaint").json()["items"][0]
    r = client.get(f"/results/{result['id']}/mesh.glb", headers={"Accept-Encoding": "gzip"})
    assert r.status_code == 200 and r.headers["content-type"] == "model/gltf-binary"
    doc, _ = parse_glb(r.content if r.content[:4] == b"glTF" else gzip.decompress(r.content))
    assert doc["images"] and doc["accessors"][0]["count"] == result["num_vertices"] + 2
    client.delete(f"/scenes/{scene_id}?cascade=true")
