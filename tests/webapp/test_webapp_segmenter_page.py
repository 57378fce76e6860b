"""The scene page of a predicted scene on a service whose ``LASST_SEGMENTER_MODEL`` names a saved
CLIPSeg: it names the model and the command that finds objects, not the setting to configure
(the default service of the other tests has none: its pages say what to set)."""
from __future__ import annotations

import httpx
import pytest

from lasst_server_testlib import fresh_pg_schema, migrated_api, pg_url_for_schema
from test_webapp_auth import sign_in


@pytest.fixture(scope="module")
def segmenter_service(webapp_redis, webapp_clip, tmp_path_factory):
    from lasst.testing import save_tiny_clipseg

    clipseg = save_tiny_clipseg(tmp_path_factory.mktemp("clipseg"))
    with fresh_pg_schema("webappseg") as schema, migrated_api(
            tmp_path_factory.mktemp("seg-data"), webapp_clip, pg_url_for_schema(schema),
            webapp_redis, tmp_path_factory.mktemp("seg-logs"),
            LASST_SEGMENTER_MODEL=str(clipseg)) as service:
        service.clipseg = clipseg
        yield service


def test_a_configured_segmenter_is_named_with_its_command(segmenter_service, tmp_path):
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_ply

    mesh = write_scan_ply(make_scan_room(seed=4, step=0.3, doorway=True), tmp_path / "flat.ply",
                          textured=False)
    with mesh.open("rb") as f:
        r = segmenter_service.client.post("/scenes", files={"mesh": ("flat.ply", f.read())},
                                          data={"labels": "auto"})
    assert r.status_code == 201, r.text
    c: httpx.Client = sign_in(segmenter_service.base_url)
    try:
        html = c.get(f"/app/scenes/{r.json()['id']}").text
    finally:
        c.close()
    assert f"The segmentation model {segmenter_service.clipseg} is configured" in html
    assert f"--segmenter {segmenter_service.clipseg}" in html
    assert "set LASST_SEGMENTER_MODEL" not in html
    assert "These labels were predicted, not uploaded" in html
