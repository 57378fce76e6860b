"""The API's choices and defaults are lasst's: a field a request leaves out means lasst's default."""
from __future__ import annotations

import dataclasses
import typing

import pytest

from lasst.settings import StylizeSettings
from server.core.errors import Invalid
from server.jobs.job_settings import full_settings
from server.jobs.schemas import JobCreate


@pytest.mark.parametrize("name", ["sampling", "mask", "regularization"])
def test_choices_and_defaults_come_from_lasst(name):
    lasst_field = {f.name: f for f in dataclasses.fields(StylizeSettings)}[name]
    api_field = JobCreate.model_fields[name]
    assert api_field.default == lasst_field.default
    assert set(typing.get_args(api_field.annotation)) == set(lasst_field.metadata["choices"])


def test_a_request_without_settings_runs_with_every_lasst_default():
    from server.core.settings import Settings
    from server.jobs.service import build_job_settings

    body = JobCreate(scene_id="x", prompts={"floor": "wooden floor"})
    assert build_job_settings(Settings(), body) == StylizeSettings().to_dict()
    body = JobCreate(scene_id="x", prompts={"floor": "wood"}, iterations=5, mask="none")
    stored = build_job_settings(Settings(), body)
    assert stored == StylizeSettings(iterations=5, mask="none").to_dict()


def test_bad_settings_are_invalid_with_lasst_message():
    with pytest.raises(Invalid, match="sampling must be one of"):
        full_settings({"sampling": "random"})


def test_the_api_serves_every_file_a_run_writes():
    from lasst.output_files import MESH_FORMATS
    from lasst.pipeline import OUTPUT_FILES
    from server.core.storage import EXPORT_FORMATS, RESULT_FILES

    exports = [MESH_FORMATS[f] for f in EXPORT_FORMATS]
    assert sorted(RESULT_FILES.values()) == sorted(set(OUTPUT_FILES) | set(exports))
    assert {"scene.glb", "scene.ply"} <= set(RESULT_FILES.values())


def test_the_api_and_the_worker_parent_do_not_load_torch():
    import subprocess
    import sys

    code = ("import sys, server.app, worker.tasks, server.cli\n"
            "print('torch' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_the_server_owns_the_run_settings_a_job_may_not_choose():
    from lasst.settings import RUN_SETTINGS
    from server.jobs.job_settings import JOB_RUN_SETTINGS, SERVER_OWNED_SETTINGS

    assert SERVER_OWNED_SETTINGS == set(RUN_SETTINGS) - JOB_RUN_SETTINGS
    assert SERVER_OWNED_SETTINGS == {"device", "threads", "precision", "mlp_precision", "compile",
                                     "render_threads"}
