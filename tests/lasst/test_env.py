"""``lasst.env``: the library's commands read their ``LASST_*`` variables in one place."""
from __future__ import annotations

import pytest

from lasst.env import DEFAULT_CLIP_MODEL, read_env


def test_the_variables_as_set_and_unset():
    env = read_env({"LASST_CLIP_MODEL": "/models/clip", "LASST_SEGMENTER_MODEL": "",
                    "LASST_MAX_EXPERIMENT_JOBS": "12", "HOME": "/root"})
    assert env.clip_model == "/models/clip" and env.segmenter_model is None
    assert env.api_token is None and env.max_experiment_jobs == 12
    assert read_env({}).max_experiment_jobs is None
    assert DEFAULT_CLIP_MODEL == "openai/clip-vit-base-patch32"


def test_a_bad_number_is_one_sentence():
    with pytest.raises(ValueError, match="LASST_MAX_EXPERIMENT_JOBS must be an integer; got 'ten'"):
        read_env({"LASST_MAX_EXPERIMENT_JOBS": "ten"}).max_experiment_jobs


def test_this_process_environment_is_read_at_the_call(monkeypatch):
    monkeypatch.setenv("LASST_API_TOKEN", "secret")
    assert read_env().api_token == "secret"
    monkeypatch.delenv("LASST_API_TOKEN")
    assert read_env().api_token is None
