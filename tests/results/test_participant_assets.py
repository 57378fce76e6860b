"""What a study over methods would send of one real room: a lasst job's result, a remeshed
vertex-coloured PLY, a UV-textured GLB, an OBJ + MTL + JPG and the original are, file by
file, the same number of bytes on the wire, the same length inflated and the same GLB JSON;
only the colours and positions differ."""
from __future__ import annotations

import gzip
import uuid

from results_fixtures import SCANNET, SCANNET_LABELS, upload_form


def test_every_method_of_a_room_is_sent_alike(fresh, client, scans, written, results_env):
    from lasst.scene import load_scene, write_obj
    from lasst.scene.export import parse_glb
    from server.core.db import get_sessionmaker, utcnow
    from server.core.models import Job
    from server.core.settings import get_settings
    from server.results.participant import room_files

    mesh, labels = scans / SCANNET, scans / SCANNET_LABELS
    scene = client.post("/scenes", data={"name": "scene0470_00"},
                        files=[("mesh", (mesh.name, mesh.read_bytes())),
                               ("labels", (labels.name, labels.read_bytes()))]).json()
    sources = [("scene", scene["id"])]
    for kind, method in (("remeshed_ply", "remesh"), ("textured_glb", "texpaint"),
                         ("obj_mtl_jpg", "text2mesh")):
        data, files = upload_form(written[kind], method)
        r = client.post(f"/scenes/{scene['id']}/results", data=data, files=files)
        assert r.status_code in (200, 201), r.text
        sources.append(("result", r.json()["id"]))
    storage = get_settings().storage
    job_id = str(uuid.uuid4())
    room = load_scene(mesh)
    out = results_env["data_dir"] / "results" / job_id
    out.mkdir(parents=True)
    write_obj(out / "scene.obj", room.vertices, room.faces, room.colors[:, ::-1])
    session = get_sessionmaker()()
    try:
        session.add(Job(id=job_id, scene_id=scene["id"], prompts={"floor": "wooden floor"},
                        forbidden=[], settings={}, status="succeeded",
                        result_dir=storage.result_ref(job_id), created_at=utcnow()))
        session.commit()
        sources.append(("job", job_id))
        keys = room_files(session, storage, scene["id"], sources, "study_cache/test-study")
        again = room_files(session, storage, scene["id"], sources, "study_cache/test-study")
    finally:
        session.close()
    assert again == keys and len(keys) == 5
    sent = {s: (results_env["data_dir"] / k).read_bytes() for s, k in keys.items()}
    assert len({len(b) for b in sent.values()}) == 1, {s: len(b) for s, b in sent.items()}
    assert len({b[:4] for b in sent.values()}) == 1            # one gzip header, flags alike
    glbs = {s: gzip.decompress(b) for s, b in sent.items()}
    assert len({len(b) for b in glbs.values()}) == 1
    chunks = {b[20:20 + int.from_bytes(b[12:16], "little")] for b in glbs.values()}
    assert len(chunks) == 1
    doc = parse_glb(next(iter(glbs.values())))[0]
    assert doc["accessors"][0]["count"] == 67465 + 2
    assert len({b[20 + len(next(iter(chunks))):] for b in glbs.values()}) == 5
    # Nothing in a file names a method or a kind of source.
    for b in glbs.values():
        text = b[20:20 + len(next(iter(chunks)))].decode()
        for word in ("remesh", "texpaint", "text2mesh", "lasst", "trimesh", "job", "result"):
            assert word not in text.lower()
