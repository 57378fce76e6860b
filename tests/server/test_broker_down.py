"""With the broker unreachable: /healthz says so (503) and a job is refused (503), leaving no row."""
from __future__ import annotations

import httpx

from lasst_server_testlib import TOKEN, base_env, free_port, start_api, stop_proc


def test_broker_unreachable(pg_service, scannet_pair, tmp_path):
    dead_broker = f"redis://127.0.0.1:{free_port()}/5"
    env = base_env(tmp_path / "data", tmp_path, LASST_DATABASE_URL=pg_service.db_url,
                   LASST_BROKER_URL=dead_broker, LASST_API_TOKEN=TOKEN,
                   LASST_RECOVER_ON_STARTUP="false")
    proc, url = start_api(env, tmp_path / "api.log")
    try:
        client = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60)
        health = client.get("/healthz")
        assert health.status_code == 503
        body = health.json()
        assert body["status"] == "degraded" and body["database"]["ok"] and not body["broker"]["ok"]

        mesh, labels = scannet_pair
        scene = client.post("/scenes", files={"mesh": (mesh.name, mesh.read_bytes()),
                                              "labels": (labels.name, labels.read_bytes())})
        assert scene.status_code == 201, scene.text
        before = pg_service.count_rows("jobs")
        r = client.post("/jobs", json={"scene_id": scene.json()["id"],
                                       "prompts": {"floor": "wooden floor"}, "iterations": 2},
                        headers={"Idempotency-Key": "broker-down"})
        assert r.status_code == 503 and "broker" in r.json()["detail"], r.text
        assert pg_service.count_rows("jobs") == before
        client.close()
    finally:
        stop_proc(proc)
