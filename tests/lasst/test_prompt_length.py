"""Prompts CLIP would cut are refused, never truncated: the count (the model's tokenizer, or the
lower bound where it is absent), the sentence, the texts a run encodes, and `lasst stylize`.

The tiny test vocabulary splits most words into several tokens where real CLIP has one, so the
tests never assume a count: they take it from the tokenizer and check the limit at its boundary,
and the 125-word prompt is over 77 tokens under any CLIP vocabulary (more than 77 words)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lasst.prompts import (CLIP_CONTEXT_TOKENS, PromptTooLongError, check_prompt_tokens,
                           clip_texts, estimated_counter, guide_counter,
                           load_token_counter, min_clip_tokens)
from lasst.settings import StylizeSettings
from lasst.testing.synthetic import make_room, write_scannet_pair
from lasst.testing import _CORPUS, LONG_PROMPT

TEMPLATE = "a room with {}"
REPO = Path(__file__).resolve().parents[2]


def exact_count(guide, text: str) -> int:
    return len(guide.tokenizer(text)["input_ids"])


def test_the_long_prompt_is_refused_naming_limit_and_count(tiny_clip):
    counter = guide_counter(tiny_clip)
    assert counter.exact and counter.limit == 77
    n = exact_count(tiny_clip, TEMPLATE.format(LONG_PROMPT))
    with pytest.raises(PromptTooLongError) as err:
        check_prompt_tokens([("floor", LONG_PROMPT)], StylizeSettings(), counter)
    msg = str(err.value)
    assert f"is {n} tokens long" in msg and "limit of 77 tokens" in msg, msg
    assert "'floor'" in msg and msg.count(". ") == 0 and "\n" not in msg


def test_the_limit_at_its_boundary(tiny_clip):
    """The longest run of words that fits is accepted, one word more is refused."""
    counter = guide_counter(tiny_clip)
    words: list[str] = []
    for w in _CORPUS * 10:
        if exact_count(tiny_clip, TEMPLATE.format(" ".join(words + [w]))) > 77:
            longer = " ".join(words + [w])
            break
        words.append(w)
    fits = " ".join(words)
    assert exact_count(tiny_clip, TEMPLATE.format(fits)) <= 77
    check_prompt_tokens([("floor", fits)], {"mask": "gt", "forbidden": []}, counter)
    # Where no tokenizer is at hand the lower bound lets it through too.
    check_prompt_tokens([("floor", fits)], {"mask": "gt", "forbidden": []}, estimated_counter())
    with pytest.raises(PromptTooLongError, match="limit of 77 tokens"):
        check_prompt_tokens([("floor", longer)], {"mask": "gt", "forbidden": []}, counter)


@pytest.mark.parametrize("text", [
    "a room with wooden floor", LONG_PROMPT, "Café crème, déjà-vu: naïve façade!",
    "e\u0301te\u0301 \u00e9t\u00e9", "room 1234567890 with 42 chairs", "a\tb\x00c\x1fd",
    "床 和 桌子 wooden 床桌", "emoji 🛋️🪑 and ✨✨✨", "it's the cat's ''' ...!!! ???",
    "İstanbul ǅemal ﬁne ﬂoor", "<|startoftext|> floor <|endoftext|>", "x" * 300,
])
def test_the_lower_bound_never_exceeds_the_tokenizer(tiny_clip, text):
    assert min_clip_tokens(text) <= exact_count(tiny_clip, text)


def test_the_lower_bound_alone_refuses_the_long_prompt():
    n = min_clip_tokens(TEMPLATE.format(LONG_PROMPT))
    assert n >= 125 + 3 + 2
    with pytest.raises(PromptTooLongError) as err:
        check_prompt_tokens([("floor", LONG_PROMPT)], StylizeSettings(), estimated_counter())
    assert f"is at least {n} tokens long" in str(err.value)


def test_texts_of_a_run():
    pairs = [("floor", "wooden floor"), ("wall", "brick wall"), ("sofa", "image:/x.png")]
    texts = [t for _, t in clip_texts(pairs, TEMPLATE, "gt", ("human face",))]
    assert texts == ["a room with wooden floor", "a room with brick wall", "human face"]
    joined = clip_texts(pairs[:2], TEMPLATE, "none")
    assert joined[-1] == ("the prompts joined for mask=none (in the template 'a room with {}')",
                          "a room with wooden floor,brick wall")


def test_prompts_that_fit_alone_but_not_joined(tiny_clip):
    counter = guide_counter(tiny_clip)
    words: list[str] = []
    while exact_count(tiny_clip, TEMPLATE.format(" ".join(words))) <= 45:
        words.append(_CORPUS[len(words) % len(_CORPUS)])
    half = " ".join(words)
    assert exact_count(tiny_clip, TEMPLATE.format(half)) <= 77
    assert exact_count(tiny_clip, TEMPLATE.format(f"{half},{half}")) > 77
    pairs = [("floor", half), ("wall", half)]
    check_prompt_tokens(pairs, StylizeSettings(mask="gt"), counter)
    with pytest.raises(PromptTooLongError, match="joined for mask=none"):
        check_prompt_tokens(pairs, StylizeSettings(mask="none"), counter)


def test_encode_text_refuses_rather_than_cuts(tiny_clip):
    text = TEMPLATE.format(LONG_PROMPT)
    with pytest.raises(PromptTooLongError, match="limit of 77 tokens"):
        tiny_clip.encode_text([text])
    # what fits is encoded as before
    assert torch.isfinite(tiny_clip.encode_text([TEMPLATE.format("wooden floor")])).all()


def test_load_token_counter(tiny_clip_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "empty-hf-home"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    exact = load_token_counter(str(tiny_clip_dir))
    assert exact.exact and exact.limit == CLIP_CONTEXT_TOKENS
    # A model directory without its tokenizer, a missing directory and a hub id not in the cache:
    # the lower bound (transformers would build an empty tokenizer from such a directory).
    no_tokenizer = tmp_path / "weights-only"
    no_tokenizer.mkdir()
    shutil.copy(tiny_clip_dir / "config.json", no_tokenizer / "config.json")
    for model in (no_tokenizer, tmp_path / "nope", "lasst-test/not-in-any-cache"):
        counter = load_token_counter(str(model))
        assert not counter.exact and counter.limit == 77, model
        assert counter.count("a room with wooden floor") == 5 + 2


def test_cli_refuses_the_long_prompt_with_exit_2(tiny_clip_dir, tmp_path):
    mesh, _ = write_scannet_pair(make_room(seed=0, target_vertices=2000), tmp_path)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "lasst", "stylize", str(mesh), "--prompt", f"floor={LONG_PROMPT}",
         "--clip", str(tiny_clip_dir), "--iterations", "2", "-o", str(out)],
        capture_output=True, text=True, timeout=300, cwd=REPO,
        env={**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONPATH": str(REPO)})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("lasst: error: the prompt for 'floor'"), lines
    assert "limit of 77 tokens" in lines[0] and "tokens long" in lines[0]
    assert not out.exists()


@pytest.fixture
def long_experiment(tmp_path, tiny_clip_dir):
    mesh, _ = write_scannet_pair(make_room(seed=2, target_vertices=800), tmp_path / "a",
                                 "scene0002_00")
    toml = tmp_path / "long.toml"
    toml.write_text(f'name = "long"\nseeds = [0]\niterations = 1\nclip = "{tiny_clip_dir}"\n'
                    f'[scenes.a]\ndataset = "scannet"\nmesh = "{mesh.relative_to(tmp_path)}"\n'
                    f'[[runs]]\nscene = "a"\nprompts = {{ floor = "{LONG_PROMPT}" }}\n')
    return toml


def _lasst(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lasst", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd,
                          env={**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONPATH": str(REPO)})


def test_experiment_run_refuses_before_any_job(long_experiment, tmp_path):
    out = tmp_path / "results"
    proc = _lasst("experiment", "run", long_experiment, "--out", out, "--quiet", cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert "limit of 77 tokens" in lines[-1] and lines[-1].startswith("lasst: error:"), lines
    assert not (out / "runs").exists()


def test_experiment_submit_refuses_before_any_upload(long_experiment, tmp_path):
    # No service listens there: the refusal must come before the first request.
    proc = _lasst("experiment", "submit", long_experiment, "--url", "http://127.0.0.1:9",
                  cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "is at least" in lines[0] and "limit of 77 tokens" in lines[0]
    assert "cannot reach" not in proc.stderr
