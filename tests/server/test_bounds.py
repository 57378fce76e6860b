"""Every setting a job may set is bounded by ``lasst.settings`` metadata and the job's worst-case
memory by ``LASST_MAX_JOB_MEMORY_MB``: the API refuses what is outside (422, one sentence naming
the setting and its range, nothing stored), and a worker refuses it again before allocating
anything, on PostgreSQL and on SQLite."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
import typing

import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session

from lasst.settings import StylizeSettings
from server.jobs.job_settings import SERVER_OWNED_SETTINGS
from server.jobs.schemas import TOP_LEVEL_SETTINGS

FIELDS = {f.name: f for f in dataclasses.fields(StylizeSettings)}
HINTS = typing.get_type_hints(StylizeSettings)
JOB_OPTIONS = sorted(set(FIELDS) - SERVER_OWNED_SETTINGS - set(TOP_LEVEL_SETTINGS))

#: Requests that were once accepted and then took the worker down or failed at run time.
UNBOUNDED = [
    ({"fourier_features": 10**9}, ["fourier_features", "between 1 and 4096"]),
    ({"n_augs": 10**6}, ["n_augs", "between 1 and 32"]),
    ({"search_candidates": 10**9}, ["search_candidates", "between"]),
    ({"n_views": 10**5}, ["n_views", "between 1 and 64"]),
    ({"mlp_width": 10**7}, ["mlp_width", "between 1 and 4096"]),
    ({"text_template": "{} {}"}, ["text_template", "exactly once"]),
    ({"text_template": "a room with {0}"}, ["text_template", "exactly once"]),
    ({"text_template": "{name} and {}"}, ["text_template"]),
    ({"lr": float("nan")}, ["lr", "between"]),
]


def test_every_setting_a_job_may_set_is_bounded():
    """The one place: each field's metadata bounds it (numbers, tuples, strings), or its choices."""
    for name, f in FIELDS.items():
        hint = HINTS[name]
        meta = f.metadata
        if hint is bool or "choices" in meta:
            continue
        if hint is str or hint == tuple[str, ...]:
            assert "max_length" in meta, f"{name} has no max_length"
        else:
            assert "min" in meta and "max" in meta, f"{name} has no min/max"
        if hint == tuple[str, ...]:
            assert "max_items" in meta, name
        StylizeSettings.from_dict({})  # every default is inside its bounds


def _post(service, scene_id: str, options: dict):
    body = {"scene_id": scene_id, "prompts": {"floor": "wooden floor"}, "iterations": 2,
            "options": options}
    return service.client.post("/jobs", content=json.dumps(body),
                               headers={"Content-Type": "application/json"})


@pytest.fixture()
def scene(any_service, scannet_pair):
    mesh, labels = scannet_pair
    r = any_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    return r.json()


def test_the_api_refuses_each_setting_outside_its_bounds(any_service, scene):
    jobs = any_service.count_rows("jobs")
    for options, words in UNBOUNDED:
        r = _post(any_service, scene["id"], options)
        assert r.status_code == 422, (options, r.text)
        detail = r.json()["detail"]
        for w in words:
            assert w in detail, (options, detail)
    # Every bounded field, one past its maximum: refused with its own name and range.
    for name in JOB_OPTIONS:
        meta = FIELDS[name].metadata
        if "max" not in meta:
            continue
        too_big = meta["max"] * 10 + 1
        default = FIELDS[name].default
        value = [too_big] * len(default) if isinstance(default, tuple) else too_big
        r = _post(any_service, scene["id"], {name: value})
        assert r.status_code == 422, (name, r.text)
        detail = r.json()["detail"]
        assert detail.startswith(f"{name} must be between") and f"{meta['max']:g}" in detail, detail
    assert any_service.count_rows("jobs") == jobs


def test_the_api_refuses_a_job_over_the_memory_budget(any_service, scene):
    jobs = any_service.count_rows("jobs")
    r = _post(any_service, scene["id"], {"n_views": 64, "n_augs": 16})  # each inside its bounds
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "LASST_MAX_JOB_MEMORY_MB" in detail and "4,096 MiB" in detail and "CLIP" in detail, detail
    assert any_service.count_rows("jobs") == jobs
    ok = any_service.post_job(scene["id"], {"floor": "wooden floor"})  # the fast test job fits
    assert ok.status_code == 202, ok.text
    assert any_service.client.delete(f"/jobs/{ok.json()['id']}").status_code == 204


def _insert_and_send(service, scene_id: str, settings: dict) -> str:
    """A job row the API never checked (an older server, a hand-made row), sent to the queue."""
    from server.jobs import lifecycle

    full = {**StylizeSettings().to_dict(), **settings}
    row = lifecycle.new_job(scene_id=scene_id, prompts={"floor": "wooden floor"},
                            forbidden=list(full["forbidden"]), settings=full, clip_model="",
                            iterations=full["iterations"], category_count=1)
    engine = sa.create_engine(service.db_url)
    try:
        with Session(engine) as session:
            session.add(row)
            session.commit()
            job_id = row.id
    finally:
        engine.dispose()
    subprocess.run([sys.executable, "-c", f"from server.jobs.workers import send_job; "
                    f"send_job({job_id!r})"], env=service.env, check=True, timeout=60)
    return job_id


def test_the_worker_refuses_what_the_api_would(any_service, any_worker, scene):
    s = any_service
    any_worker(LASST_MAX_JOB_MEMORY_MB="1500")
    t0 = time.monotonic()
    unbounded = _insert_and_send(s, scene["id"], {"fourier_features": 10**9, "iterations": 2})
    job = s.wait_status(unbounded, ("failed",), timeout=120)
    assert "fourier_features must be between 1 and 4096" in job["error"], job["error"]
    template = _insert_and_send(s, scene["id"], {"text_template": "{} {}", "iterations": 2})
    job = s.wait_status(template, ("failed",), timeout=60)
    assert "text_template" in job["error"], job["error"]
    # Inside every bound, over this worker's budget (the API's is larger): refused by the worker.
    heavy = _insert_and_send(s, scene["id"], {"n_views": 16, "n_augs": 2, "iterations": 2})
    job = s.wait_status(heavy, ("failed",), timeout=60)
    assert "LASST_MAX_JOB_MEMORY_MB" in job["error"] and "1,500 MiB" in job["error"], job["error"]
    assert job["progress"]["iteration"] is None  # it never started optimising
    assert time.monotonic() - t0 < 120
    # The worker is still there for a job within its budget.
    ok = s.post_job(scene["id"], {"floor": "wooden floor"}, iterations=2)
    assert ok.status_code == 202, ok.text
    s.wait_status(ok.json()["id"], ("succeeded",), timeout=120)
