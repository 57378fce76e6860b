"""A 3RScan scan as it is published, stored by the real service (PostgreSQL, the upload's own
service function; the file is larger than the test service's upload cap) and served by the
running API: its labels are the NYU40 ids of ``labels.instances.annotated.v2.ply`` (not its
instance ids), and ``labels=auto`` labels it z up as the 3RScan layout says."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"
RSCAN = SCANS / "3rscan_0ad2d3a7" / "labels.instances.annotated.v2.ply"
needs_scan = pytest.mark.skipif(not RSCAN.is_file(), reason=f"the real 3RScan scan {RSCAN} is "
                                "not there (../shared/scans beside the repository)")


def _store(service, fields: dict) -> dict:
    import sqlalchemy as sa
    from sqlalchemy.orm import Session

    from server.core.storage import LocalStorage
    from server.scenes.service import create_scene_from_upload
    from server.scenes.uploads import StagedFile, StagedUpload

    storage = LocalStorage(service.data_dir)
    staged = StagedUpload(dir=storage.new_staging_dir(), fields={"dataset": "other", **fields})
    part = staged.dir / "upload.part"
    shutil.copyfile(RSCAN, part)
    staged.files["mesh"] = StagedFile(field="mesh", path=part, filename=RSCAN.name,
                                      size=part.stat().st_size, head=part.read_bytes()[:64])
    engine = sa.create_engine(service.db_url)
    try:
        with Session(engine) as session:
            stored = create_scene_from_upload(session, storage, staged)
    finally:
        staged.cleanup()
        engine.dispose()
    r = service.client.get(f"/scenes/{stored.id}")
    assert r.status_code == 200, r.text
    return r.json()


@needs_scan
def test_rscan_upload_reads_nyu40(pg_service):
    scene = _store(pg_service, {})
    assert scene["has_labels"] is True
    names = {c["name"] if isinstance(c, dict) else c for c in scene["categories"]}
    assert {"wall", "floor", "ceiling", "toilet"} <= names, scene["categories"]


@needs_scan
def test_rscan_upload_labels_auto_is_z_up(pg_service):
    scene = _store(pg_service, {"labels": "auto", "name": "bathroom B rescanned"})
    structure = scene["labels_provenance"]["structure"]
    assert structure["up_axis"] == "+z" and "3RScan" in structure["up_how"], structure
