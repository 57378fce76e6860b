"""A 3RScan scan as it is published, uploaded to the real service (uvicorn on PostgreSQL +
Redis): its labels are the NYU40 ids of ``labels.instances.annotated.v2.ply`` (not its instance
ids), and ``labels=auto`` labels it z up as the 3RScan layout says."""
from __future__ import annotations

from pathlib import Path

import pytest

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "scans"
RSCAN = SCANS / "3rscan_0ad2d3a7" / "labels.instances.annotated.v2.ply"
needs_scan = pytest.mark.skipif(not RSCAN.is_file(), reason=f"the real 3RScan scan {RSCAN} is "
                                "not there (../shared/scans beside the repository)")


def _post(service, mesh: Path, **data):
    files = {"mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream")}
    return service.client.post("/scenes", files=files, data={"dataset": "other", **data})


@needs_scan
def test_rscan_upload_reads_nyu40(pg_service):
    r = _post(pg_service, RSCAN)
    assert r.status_code == 201, r.text
    scene = r.json()
    assert scene["has_labels"] is True
    names = {c["name"] if isinstance(c, dict) else c for c in scene["categories"]}
    assert {"wall", "floor", "ceiling", "toilet"} <= names, scene["categories"]


@needs_scan
def test_rscan_upload_labels_auto_is_z_up(pg_service):
    r = _post(pg_service, RSCAN, labels="auto", name="bathroom B rescanned")
    assert r.status_code == 201, r.text
    structure = r.json()["labels_provenance"]["structure"]
    assert structure["up_axis"] == "+z" and "3RScan" in structure["up_how"], structure
