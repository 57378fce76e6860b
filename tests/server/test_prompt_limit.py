"""Prompts CLIP would cut, at the service: ``POST /jobs`` and ``POST /experiments`` answer 422 with
the limit and the count (the configured model's tokenizer), and create nothing; an API without the
model's tokenizer refuses by the lower bound, and the worker's tokenizer refuses what that lets
through (the job fails with the same sentence, before anything runs)."""
from __future__ import annotations

import html
import re
import shutil

import httpx
import pytest

from lasst.testing import LONG_PROMPT
from lasst_server_testlib import (FAST_OPTIONS, TOKEN, Worker, migrated_api,
                                  pg_url_for_schema)

#: Thirty words the tiny test vocabulary knows nothing of: about 35 tokens by the lower bound
#: (one per word), several times that for the tiny tokenizer (a few letters per token).
RARE_WORDS = " ".join(["quixotic", "zephyr", "jukebox", "kvetch", "pyjama", "oxbow"] * 5)
HUB_ID = "lasst-test/tiny-clip"


def tiny_count(tiny_clip, text: str) -> int:
    from transformers import CLIPTokenizerFast

    return len(CLIPTokenizerFast.from_pretrained(str(tiny_clip))(text)["input_ids"])


@pytest.fixture(scope="module")
def scene_id(pg_service, scannet_pair):
    r = pg_service.upload_scene(*scannet_pair)
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.mark.parametrize("change, words", [
    ({"prompts": {"floor": LONG_PROMPT}}, ["the prompt for 'floor'"]),
    ({"prompts": {"floor": "wooden floor"}, "forbidden": [LONG_PROMPT]},
     ["the forbidden prompt 'a warm honey"]),
])
def test_post_jobs_refuses_with_the_count(pg_service, scene_id, tiny_clip, change, words):
    before = pg_service.count_rows("jobs")
    r = pg_service.post_job(scene_id, **change)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    text = change.get("forbidden", [f"a room with {LONG_PROMPT}"])[0]
    n = tiny_count(tiny_clip, text)
    assert f"is {n} tokens long" in detail and "limit of 77 tokens" in detail, detail
    assert all(w in detail for w in words), detail
    assert pg_service.count_rows("jobs") == before


def test_post_experiments_refuses_with_the_count(pg_service, scene_id, tiny_clip):
    before = {t: pg_service.count_rows(t) for t in ("experiments", "experiment_jobs", "jobs")}
    body = {"name": "long", "iterations": 2, "options": dict(FAST_OPTIONS),
            "runs": [{"scene_id": scene_id, "prompts": {"wall": "brick wall",
                                                        "floor": LONG_PROMPT}}]}
    r = pg_service.client.post("/experiments", json=body)
    assert r.status_code == 422, r.text
    n = tiny_count(tiny_clip, f"a room with {LONG_PROMPT}")
    detail = r.json()["detail"]
    assert detail.startswith("run 0 on scene "), detail
    assert f"the prompt for 'floor' (in the template 'a room with {{}}') is {n} tokens long" \
        in detail and "limit of 77 tokens" in detail, detail
    assert {t: pg_service.count_rows(t) for t in before} == before


def test_the_web_app_form_shows_the_refusal(pg_service, scene_id, tiny_clip):
    """The new-job form goes through the same service function: the page answers 422 with the
    sentence, keeping what was typed."""
    def csrf(page: str) -> str:
        return re.search(r'name="csrf_token" value="([^"]+)"', page).group(1)

    with httpx.Client(base_url=pg_service.base_url, timeout=30) as c:
        login = c.get("/app/login").text
        r = c.post("/app/login", data={"token": TOKEN, "csrf_token": csrf(login)})
        assert r.status_code == 303, r.text
        page = c.get(f"/app/scenes/{scene_id}").text
        before = pg_service.count_rows("jobs")
        r = c.post(f"/app/scenes/{scene_id}/jobs", data={
            "csrf_token": csrf(page), "category": ["floor"], "prompt": [LONG_PROMPT],
            "sampling": "lasst", "mask": "gt", "regularization": "hsv", "iterations": "2",
            "seed": "1", "options": ""})
    n = tiny_count(tiny_clip, f"a room with {LONG_PROMPT}")
    text = html.unescape(r.text)
    assert r.status_code == 422, text[:500]
    assert f"is {n} tokens long with CLIP's start and end tokens, over CLIP's limit of 77 " \
        "tokens" in text
    assert LONG_PROMPT in text                        # kept in the form
    assert pg_service.count_rows("jobs") == before


def _hub_cache(home, model_dir) -> None:
    """``model_dir`` as the Hugging Face cache holds a downloaded model (``HUB_ID``)."""
    repo = home / "hub" / ("models--" + HUB_ID.replace("/", "--"))
    commit = "0" * 40
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    shutil.copytree(model_dir, repo / "snapshots" / commit)


def test_without_the_tokenizer_the_api_bounds_and_the_worker_decides(
        pg_service, pg_schema, redis_url, tiny_clip, scannet_pair, tmp_path):
    """A deployment whose API machine has no copy of the model (only its workers do)."""
    worker_home, api_home = tmp_path / "worker-hf", tmp_path / "api-hf"
    _hub_cache(worker_home, tiny_clip)
    api_home.mkdir()
    with migrated_api(tmp_path / "data", tiny_clip, pg_url_for_schema(pg_schema), redis_url,
                      tmp_path, LASST_CLIP_MODEL=HUB_ID, HF_HOME=str(api_home)) as api:
        r = api.upload_scene(*scannet_pair)
        assert r.status_code == 201, r.text
        scene = r.json()["id"]
        refused = api.post_job(scene, {"floor": LONG_PROMPT})
        assert refused.status_code == 422, refused.text
        assert "is at least 1" in refused.json()["detail"], refused.text   # >= 130 tokens
        assert "limit of 77 tokens" in refused.json()["detail"]

        # Within the lower bound, over the limit for the model's own tokenizer.
        n = tiny_count(tiny_clip, f"a room with {RARE_WORDS}")
        assert n > 77
        accepted = api.post_job(scene, {"floor": RARE_WORDS})
        assert accepted.status_code == 202, accepted.text
        worker = Worker({**api.env, "HF_HOME": str(worker_home)}, tmp_path / "worker.log").start()
        try:
            job = api.wait_status(accepted.json()["id"], ("failed",), timeout=120)
        finally:
            worker.stop()
        assert job["error"] == (f"the prompt for 'floor' (in the template 'a room with {{}}') is "
                                f"{n} tokens long with CLIP's start and end tokens, over CLIP's "
                                f"limit of 77 tokens; shorten it"), job
        assert job["progress"]["iteration"] in (None, 0), job
