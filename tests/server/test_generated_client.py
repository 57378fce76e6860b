"""A client generated from the service's own OpenAPI document works: ``openapi-python-client``
writes a Python package from ``/openapi.json`` of a running `lasst serve` (embedded worker, tiny
CLIP), and that package alone drives upload -> job -> result -> delete, with the service's errors
parsed as the document's one error body (``ErrorResponse``) and ``raise_on_unexpected_status``
on, so any status the document leaves out fails the test."""
from __future__ import annotations

import importlib
import subprocess
import sys
import time

import httpx
import pytest

from lasst_server_testlib import FAST_OPTIONS, cli_env
from test_serve import Serve

GENERATOR_CONFIG = "post_hooks: []\nproject_name_override: lasst-generated\npackage_name_override: lasst_generated\n"


@pytest.fixture(scope="module")
def serve(tiny_clip, service_metadata, tmp_path_factory):
    s = Serve(tmp_path_factory.mktemp("data"), cli_env(tiny_clip, service_metadata))
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture(scope="module")
def generated(serve, tmp_path_factory):
    out = tmp_path_factory.mktemp("generated")
    (out / "openapi.json").write_bytes(httpx.get(serve.url + "/openapi.json", timeout=30).content)
    (out / "config.yaml").write_text(GENERATOR_CONFIG)
    proc = subprocess.run(
        [sys.executable, "-m", "openapi_python_client", "generate", "--path", "openapi.json",
         "--config", "config.yaml", "--meta", "none", "--output-path", "lasst_generated"],
        cwd=out, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sys.path.insert(0, str(out))
    try:
        yield importlib.import_module("lasst_generated")
    finally:
        sys.path.remove(str(out))
        for name in [m for m in sys.modules if m.startswith("lasst_generated")]:
            del sys.modules[name]


def test_generated_client_uploads_runs_downloads_and_deletes(serve, generated, scannet_pair):
    from lasst_generated import AuthenticatedClient
    from lasst_generated.api.jobs import (create_job_jobs_post, delete_job_jobs_job_id_delete,
                                          get_job_jobs_job_id_get)
    from lasst_generated.api.results import result_obj_jobs_job_id_result_obj_get
    from lasst_generated.api.scenes import (create_scene_scenes_post,
                                            delete_scene_scenes_scene_id_delete,
                                            get_scene_scenes_scene_id_get)
    from lasst_generated.models import (CreateSceneScenesPostBody, ErrorResponse, JobCreate,
                                        JobCreateOptions, JobCreatePrompts, JobPublic, ScenePublic)
    from lasst_generated.models.create_scene_scenes_post_body_dataset import (
        CreateSceneScenesPostBodyDataset)
    from lasst_generated.types import File

    mesh, labels = scannet_pair
    client = AuthenticatedClient(base_url=serve.url, token=serve.token,
                                 raise_on_unexpected_status=True, timeout=httpx.Timeout(120))
    with client:
        with open(mesh, "rb") as m, open(labels, "rb") as lab:
            body = CreateSceneScenesPostBody(
                mesh=File(payload=m, file_name=mesh.name),
                labels=File(payload=lab, file_name=labels.name),
                dataset=CreateSceneScenesPostBodyDataset.SCANNET)
            uploaded = create_scene_scenes_post.sync_detailed(client=client, body=body)
        assert uploaded.status_code in (200, 201), uploaded.content
        scene = uploaded.parsed
        assert isinstance(scene, ScenePublic) and scene.num_vertices > 100

        job = create_job_jobs_post.sync(client=client, body=JobCreate(
            scene_id=scene.id, prompts=JobCreatePrompts.from_dict({"floor": "wooden floor"}),
            iterations=2, options=JobCreateOptions.from_dict(FAST_OPTIONS)))
        assert isinstance(job, JobPublic), job
        deadline = time.monotonic() + 300
        while not job.finished_at:
            assert time.monotonic() < deadline, job
            time.sleep(0.5)
            job = get_job_jobs_job_id_get.sync(job.id, client=client)
        assert job.status.value == "succeeded", job.error

        result = result_obj_jobs_job_id_result_obj_get.sync_detailed(job.id, client=client)
        assert result.status_code == 200 and result.content.count(b"\nv ") == scene.num_vertices

        # Errors come back as the document's error body, parsed.
        refused = create_job_jobs_post.sync_detailed(client=client, body=JobCreate(
            scene_id=scene.id, prompts=JobCreatePrompts.from_dict({"no such thing": "x"})))
        assert refused.status_code == 422 and isinstance(refused.parsed, ErrorResponse)
        assert "no such thing" in refused.parsed.detail

        assert delete_job_jobs_job_id_delete.sync_detailed(job.id, client=client).status_code == 204
        gone = get_job_jobs_job_id_get.sync_detailed(job.id, client=client)
        assert gone.status_code == 404 and isinstance(gone.parsed, ErrorResponse), gone.content
        assert delete_scene_scenes_scene_id_delete.sync_detailed(scene.id, client=client).status_code == 204
        assert get_scene_scenes_scene_id_get.sync_detailed(scene.id, client=client).status_code == 404
