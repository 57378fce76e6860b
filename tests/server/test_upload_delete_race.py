"""A content-addressed re-upload racing a delete of the same scene never answers the deleted
scene: the re-upload's reuse waits for a delete in flight to commit and then finds nothing, so it
stores the scene anew; on PostgreSQL and on SQLite. The delete in flight is held open by the
test (its own connection, the very statement the service's delete runs), then the race is also
run through the API itself."""
from __future__ import annotations

import threading

import sqlalchemy as sa

from lasst_server_testlib import distinct_copy


def _upload(service, files):
    return service.client.post("/scenes", files=files, data={"dataset": "scannet"})


def _files(mesh, labels, data: bytes):
    return {"mesh": (mesh.name, data, "application/octet-stream"),
            "labels": (labels.name, labels.read_bytes(), "application/octet-stream")}


def test_a_reupload_during_a_delete_in_flight_is_stored_anew(any_service, scannet_pair):
    mesh, labels = scannet_pair
    files = _files(mesh, labels, distinct_copy(mesh.read_bytes()))
    first = _upload(any_service, files)
    assert first.status_code == 201, first.text
    old = first.json()["id"]
    engine = sa.create_engine(any_service.db_url)
    answer: dict = {}
    try:
        with engine.connect() as conn:
            if any_service.db_url.startswith("sqlite"):
                conn.exec_driver_sql("BEGIN IMMEDIATE")
            else:
                conn.exec_driver_sql("BEGIN")
            conn.execute(sa.text("DELETE FROM scenes WHERE id = :id"), {"id": old})
            # the delete is in flight (not committed) while the same file is uploaded again
            worker = threading.Thread(target=lambda: answer.update(r=_upload(any_service, files)))
            worker.start()
            worker.join(3)
            early = answer.get("r")
            conn.commit()
        worker.join(60)
    finally:
        engine.dispose()
    r = answer["r"]
    assert early is None or early.json()["id"] != old, \
        "the re-upload answered the scene a delete in flight was removing"
    assert r.status_code == 201, (r.status_code, r.text[:300])
    new = r.json()["id"]
    assert new != old
    assert any_service.client.get(f"/scenes/{new}").status_code == 200
    assert any_service.client.get(f"/scenes/{old}").status_code == 404
    assert any_service.client.get(f"/scenes/{new}/mesh.glb").status_code == 200


def test_deletes_racing_reuploads_through_the_api_stay_consistent(any_service, scannet_pair):
    """Eight rounds of DELETE and the same upload at once, whichever wins: no error, a scene
    missing afterwards only when it is the one the delete removed (the upload came first), and
    every stored row keeps its files."""
    mesh, labels = scannet_pair
    files = _files(mesh, labels, distinct_copy(mesh.read_bytes()))
    r = _upload(any_service, files)
    assert r.status_code in (200, 201), r.text
    current = r.json()["id"]
    seen = {current}
    for _ in range(8):
        go = threading.Barrier(2)
        out: dict = {}

        def delete(scene=current):
            go.wait()
            out["delete"] = any_service.client.delete(f"/scenes/{scene}")

        def upload():
            go.wait()
            out["upload"] = _upload(any_service, files)

        threads = [threading.Thread(target=delete), threading.Thread(target=upload)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert out["delete"].status_code == 204, out["delete"].text
        up = out["upload"]
        assert up.status_code in (200, 201), (up.status_code, up.text[:300])
        answered = up.json()["id"]
        seen.add(answered)
        if any_service.client.get(f"/scenes/{answered}").status_code != 200:
            assert answered == current and up.status_code == 200, (answered, current)
        current = answered
        if any_service.client.get(f"/scenes/{current}").status_code == 404:
            again = _upload(any_service, files)
            assert again.status_code == 201, again.text
            current = again.json()["id"]
            seen.add(current)
    # Only this test's scenes: other tests' services share the schema with other data dirs.
    scenes_dir = any_service.data_dir / "scenes"
    for scene_id in seen:
        stored = any_service.client.get(f"/scenes/{scene_id}").status_code == 200
        assert (scenes_dir / scene_id).is_dir() == stored, (scene_id, stored)
