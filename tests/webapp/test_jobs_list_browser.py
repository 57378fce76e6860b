"""The jobs list names each job's experiment and variant (an experiment's jobs are no longer
identical rows), in Chromium against the real service."""
from __future__ import annotations

import pytest

from experiment_rooms import OPTIONS, write_rooms
from test_job_page_browser import _sign_in
from test_study_browser import _need_browser
from test_webapp_browser import _shoot, chromium_page, shot_dir  # noqa: F401 - a fixture

pytestmark = pytest.mark.browser


def test_jobs_list_has_experiment_and_variant_columns(webapp_service, shot_dir, tmp_path):
    _need_browser()
    from playwright.sync_api import expect

    s = webapp_service
    room = write_rooms(tmp_path / "rooms")["a"]
    r = s.upload_scene(room["mesh"], room["labels"], dataset="scannet")
    assert r.status_code in (200, 201), r.text
    body = {"name": "columns matrix", "runs": [{"scene_id": r.json()["id"],
                                                "prompts": {"floor": "a marble floor"}}],
            "variants": {"base": {}, "rgb": {"regularization": "rgb"}}, "seeds": [0],
            "iterations": 1, "options": dict(OPTIONS)}
    r = s.client.post("/experiments", json=body)
    assert r.status_code == 202, r.text
    exp = r.json()
    by_job = {c["job_id"]: c["variant"] for c in exp["cells"]}
    assert sorted(by_job.values()) == ["base", "rgb"]
    with chromium_page() as (context, page):
        _sign_in(page, s.base_url)
        page.goto(f"{s.base_url}/app/jobs")
        table = page.locator("#job-list")
        expect(table.get_by_role("columnheader", name="Experiment")).to_be_visible()
        expect(table.get_by_role("columnheader", name="Variant")).to_be_visible()
        for job_id, variant in by_job.items():
            row = table.locator(f"tr[data-job='{job_id}']")
            expect(row.locator("[data-role='experiment']")).to_have_text("columns matrix")
            expect(row.locator("[data-role='experiment'] a")).to_have_attribute(
                "href", f"/app/experiments/{exp['id']}")
            expect(row.locator("[data-role='variant']")).to_contain_text(f"{variant} seed 0")
        _shoot(page, shot_dir, "jobs-with-experiments")
