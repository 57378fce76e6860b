import os
import subprocess
import sys
import time

import pytest
import torch

from lasst.clip import ClipAugment, ModelUnavailableError, load_clip


def test_tiny_model_loads_through_the_user_path(tiny_clip_dir):
    guide = load_clip(str(tiny_clip_dir), device="cpu", precision="float32")
    assert guide.model_id == str(tiny_clip_dir)
    assert not any(p.requires_grad for p in guide.model.parameters())
    text = guide.encode_text(["a room with wooden floor", "a room with steel refrigerator"])
    assert text.shape == (2, guide.model.config.projection_dim)
    assert not torch.allclose(text[0], text[1])


def test_image_encoding_is_differentiable(tiny_clip):
    x = torch.rand(2, 3, 64, 64, requires_grad=True)     # resized to the model's size inside
    emb = tiny_clip.encode_images(x)
    emb.sum().backward()
    assert emb.shape == (2, tiny_clip.model.config.projection_dim)
    assert x.grad.abs().sum() > 0


def test_augment_shapes_and_fill(tiny_clip):
    torch.manual_seed(0)
    aug = ClipAugment(tiny_clip, (0.6, 0.9), 1.0, 0.5)
    out = aug(torch.zeros(5, 3, 224, 224))
    assert out.shape == (5, 3, 224, 224)
    # perspective fill is white (1.0) before normalisation
    white = ((1.0 - tiny_clip.mean) / tiny_clip.std).view(3)
    filled = torch.isclose(out[0, :, 0, 0], white, atol=1e-4).all() or \
        torch.isclose(out[0, :, -1, -1], white, atol=1e-4).all()
    assert filled
    # views of one batch share one draw
    x = torch.rand(1, 3, 224, 224).repeat(3, 1, 1, 1)
    y = aug(x)
    assert torch.allclose(y[0], y[1]) and torch.allclose(y[1], y[2])


def test_style_image_embedding(tiny_clip, tmp_path):
    from PIL import Image
    import numpy as np
    path = tmp_path / "style.png"
    Image.fromarray((np.random.default_rng(0).random((300, 200, 3)) * 255).astype("uint8")).save(path)
    emb = tiny_clip.encode_style_image(path)
    assert emb.shape == (1, tiny_clip.model.config.projection_dim)
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    with pytest.raises(ValueError, match="cannot be read"):
        tiny_clip.encode_style_image(bad)


def test_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(ModelUnavailableError, match="no such directory"):
        load_clip(str(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelUnavailableError, match="config.json"):
        load_clip(str(tmp_path / "empty"))


def test_unreachable_hub_fails_fast_with_instructions(tmp_path):
    env = dict(os.environ, HF_HOME=str(tmp_path / "hf"), HF_ENDPOINT="http://127.0.0.1:9")
    env.pop("HF_HUB_OFFLINE", None)
    code = ("from lasst.clip import load_clip\n"
            "load_clip('openai/clip-vit-base-patch32')\n")
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode != 0
    assert "ModelUnavailableError" in proc.stderr
    assert "openai/clip-vit-base-patch32" in proc.stderr
    assert "HF_HOME" in proc.stderr and "HF_HUB_OFFLINE" in proc.stderr
    assert time.monotonic() - start < 60


def test_offline_flag_stops_before_any_request(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(ModelUnavailableError, match="not reachable"):
        load_clip("someone/some-clip")


def test_own_crop_is_kornias_crop():
    """`crop_box` (lasst's own code) against kornia's RandomResizedCrop applied with the same
    drawn parameters, through kornia's public API."""
    import kornia.augmentation as K

    from lasst.clip import crop_box

    x = torch.rand(3, 3, 224, 224, generator=torch.Generator().manual_seed(0))
    torch.manual_seed(1)
    for scale in ((0.6, 0.9), (0.75, 0.75), (1.0, 1.0)):
        crop = K.RandomResizedCrop((224, 224), scale=scale, same_on_batch=True)
        for _ in range(10):
            params = crop.forward_parameters(x.shape)
            torch.testing.assert_close(crop_box(x, params["src"][0], 224),
                                       crop(x, params=params), atol=1e-5, rtol=0)


def test_set_crop_scale_draws_at_the_new_scale(tiny_clip):
    aug = ClipAugment(tiny_clip, (0.9, 0.9), 0.8, 0.5)
    aug.set_crop_scale((0.6, 0.6))
    torch.manual_seed(0)
    box = aug.crop.forward_parameters((1, 3, 224, 224))["src"][0]
    area = float((box[:, 0].max() - box[:, 0].min() + 1) * (box[:, 1].max() - box[:, 1].min() + 1))
    assert area / 224 ** 2 == pytest.approx(0.6, abs=0.01) or area == 224 ** 2


def test_lasst_uses_no_private_module_of_its_dependencies():
    """Private modules (a name part starting with '_') change without notice between
    releases; lasst imports only public ones (its own and the standard library's aside)."""
    import ast
    from pathlib import Path

    import lasst

    bad = []
    for path in Path(lasst.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module
                     and node.level == 0 else [])
            for name in names:
                top = name.split(".")[0]
                if top not in ("lasst", "__future__") and any(
                        p.startswith("_") for p in name.split(".")[1:]):
                    bad.append(f"{path.name}: {name}")
    assert bad == []
