"""No dead end for a scan without labels, on the real service (uvicorn on PostgreSQL + Redis, a
Celery worker process): the upload's warnings name the user's file and say the two ways on,
``labels=auto`` on the real ScanNet room stores the predicted structure with a confidence per
vertex that the API serves, and ``mask=none`` styles an unlabelled room as one prompt.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lasst_server_testlib import FAST_OPTIONS

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"
SCENE0470 = SCANS / "scene0470_00" / "scene0470_00_vh_clean_2.ply"


@pytest.fixture(scope="module")
def unlabelled_scan(tmp_path_factory):
    """A scan-like room with the hard cases of real scans, as a user names their file."""
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_ply

    room = make_scan_room(seed=3, noise=0.008, warp=0.08, doorway=True, wardrobe=True)
    path = write_scan_ply(room, tmp_path_factory.mktemp("scan") / "Living Room 2.ply",
                          up="+z", textured=False)
    return room, path


def _post(service, mesh: Path, **data):
    files = {"mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream")}
    return service.client.post("/scenes", files=files, data={"dataset": "other", **data})


def test_unlabelled_upload_names_the_users_file_and_the_ways_on(pg_service, unlabelled_scan):
    from server.scenes.service import UNLABELLED_HINT

    _, mesh = unlabelled_scan
    r = _post(pg_service, mesh)
    assert r.status_code == 201, r.text
    scene = r.json()
    assert scene["categories"] == [] and scene["has_labels"] is False
    text = " ".join(scene["warnings"])
    assert "Living Room 2.ply" in text and "mesh.ply" not in text, scene["warnings"]
    assert UNLABELLED_HINT in scene["warnings"]
    # the scene has no predicted labels to show: said plainly, not a server error
    r = pg_service.client.get(f"/scenes/{scene['id']}/predicted-structure")
    assert r.status_code == 409 and "labels=auto" in r.json()["detail"], r.text


def test_labels_auto_drops_the_no_labels_warning_and_serves_confidence(pg_service,
                                                                       unlabelled_scan):
    room, mesh = unlabelled_scan
    r = _post(pg_service, mesh, labels="auto")
    assert r.status_code == 201, r.text
    scene = r.json()
    assert not any("no semantic labels" in w for w in scene["warnings"]), scene["warnings"]
    assert scene["labels_provenance"]["confidence_file"] == "mesh.txt.confidence.txt"
    stored = pg_service.data_dir / "scenes" / scene["id"]
    assert (stored / "mesh.txt.confidence.txt").is_file()
    got = pg_service.client.get(f"/scenes/{scene['id']}/predicted-structure")
    assert got.status_code == 200, got.text
    body = got.json()
    labels, conf = np.asarray(body["labels"]), np.asarray(body["confidence"])
    assert labels.shape == conf.shape == (scene["num_vertices"],)
    assert 0 <= conf.min() and conf.max() <= 1
    assert body["provenance"] == scene["labels_provenance"]
    for k in (1, 2, 22):
        a, b = labels == k, room.labels == k
        assert (a & b).sum() / (a | b).sum() >= 0.95, k
    r = pg_service.client.get("/scenes/00000000-0000-4000-8000-000000000000/predicted-structure")
    assert r.status_code == 404


@pytest.mark.skipif(not SCENE0470.is_file(),
                    reason=f"the real ScanNet scan scene0470_00 is not at {SCENE0470} "
                           "(../shared/scans beside the repository)")
def test_labels_auto_on_the_real_scan(pg_service):
    """The real room is larger than the test service's upload cap, so it goes through the
    service function the route calls, on the same database and storage; the running API then
    serves what was stored."""
    import shutil

    import sqlalchemy as sa
    from sqlalchemy.orm import Session

    from lasst.labeling.scores import class_scores, scannet_truth
    from server.core.storage import LocalStorage
    from server.scenes.service import create_scene_from_upload
    from server.scenes.uploads import StagedFile, StagedUpload

    storage = LocalStorage(pg_service.data_dir)
    staged = StagedUpload(dir=storage.new_staging_dir(), fields={"labels": "auto",
                                                                  "dataset": "scannet"})
    part = staged.dir / "upload.part"
    shutil.copyfile(SCENE0470, part)
    staged.files["mesh"] = StagedFile(field="mesh", path=part, filename=SCENE0470.name,
                                      size=part.stat().st_size, head=part.read_bytes()[:64])
    engine = sa.create_engine(pg_service.db_url)
    try:
        with Session(engine) as session:
            stored = create_scene_from_upload(session, storage, staged)
    finally:
        staged.cleanup()
        engine.dispose()
    scene = pg_service.client.get(f"/scenes/{stored.id}").json()
    assert scene["labels_provenance"]["scene"]["source"] == SCENE0470.name
    assert not any("no semantic labels" in w for w in scene["warnings"]), scene["warnings"]
    body = pg_service.client.get(f"/scenes/{stored.id}/predicted-structure").json()
    scores = class_scores(np.asarray(body["labels"]), scannet_truth(SCENE0470))
    assert scores["floor"]["iou"] >= 0.90 and scores["wall"]["iou"] >= 0.60, scores
    names = {c["name"] for c in scene["categories"]}
    assert {"floor", "wall"} <= names and "ceiling" not in names
    # the confidence ranks the labels: the sure floor is truer than the whole floor
    conf, labels = np.asarray(body["confidence"]), np.asarray(body["labels"])
    truth = scannet_truth(SCENE0470)
    sure = (labels == 2) & (conf >= 0.9)
    assert (truth[sure] == 2).mean() > (truth[labels == 2] == 2).mean()


def test_mask_none_styles_an_unlabelled_room_as_one_prompt(pg_service, worker_factory,
                                                           unlabelled_scan):
    _, mesh = unlabelled_scan
    scene = _post(pg_service, mesh).json()
    job = {"scene_id": scene["id"], "prompts": {"floor": "a wooden floor"}, "iterations": 2,
           "seed": 1, "options": dict(FAST_OPTIONS)}
    # per category, an unlabelled room has no floor to style: refused before it is queued
    r = pg_service.client.post("/jobs", json=job)
    assert r.status_code == 422 and "not in this scene" in r.json()["detail"], r.text
    r = pg_service.client.post("/jobs", json={**job, "mask": "none"})
    assert r.status_code == 202, r.text
    worker_factory()
    done = pg_service.wait_status(r.json()["id"], ("succeeded",), timeout=240)
    assert done["settings"]["mask"] == "none"
