"""bfloat16 autocast must not change where CLIP's gradient points: d(loss)/d(image) under
bfloat16 agrees with float32 (cosine >= 0.99) on a CLIP of real shape (width 768, patch 32,
224x224) with a few layers, and the fast path's other pieces compute the reference function."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from lasst.clip import ClipAugment, load_clip
from lasst.losses import forbidden_loss, semantic_loss
from lasst.render import HitFragments, RenderContext, interpolate, rasterize, rasterize_hits
from lasst.testing import save_clip_sized
from lasst.settings import StylizeSettings
from lasst.vcdn import VCDN


@pytest.fixture(scope="module")
def wide_clip_dir(tmp_path_factory):
    # ViT-B/32's width, patch and resolution with 2 layers: real-shaped activations, seconds.
    return save_clip_sized(tmp_path_factory.mktemp("wide_clip"), hidden=768, layers=2, heads=12,
                           text_hidden=64, text_layers=1, text_heads=2, projection_dim=512)


def _image_gradient(guide, images, target, forbidden):
    x = images.clone().requires_grad_(True)
    emb = guide.encode_images(x).view(2, 5, -1)
    loss = sum(semantic_loss(emb[b], target) + forbidden_loss(emb[b], forbidden, 0.1)
               for b in range(2))
    loss.backward()
    return x.grad.flatten()


@pytest.mark.parametrize("attention,precision", [("eager", "bfloat16"), ("sdpa", "bfloat16"),
                                                 ("eager", "float16")])
def test_bf16_image_gradient_matches_float32(wide_clip_dir, attention, precision):
    f32 = load_clip(str(wide_clip_dir), "cpu", "float32", attention=attention)
    b16 = load_clip(str(wide_clip_dir), "cpu", precision, attention=attention)
    assert b16.precision == precision
    half = {"bfloat16": torch.bfloat16, "float16": torch.float16}[precision]
    assert b16.model.visual_projection.weight.dtype == half
    gen = torch.Generator().manual_seed(0)
    # smooth, render-like images (random noise would be an unrealistically hard input)
    low = torch.rand(10, 3, 14, 14, generator=gen)
    images = F.interpolate(low, size=(224, 224), mode="bilinear", align_corners=False)
    dim = f32.model.config.projection_dim
    target = torch.randn(dim, generator=gen)
    forbidden = torch.randn(4, dim, generator=gen)
    g32 = _image_gradient(f32, images, target, forbidden)
    g16 = _image_gradient(b16, images, target, forbidden)
    cos = float(F.cosine_similarity(g32, g16, dim=0))
    assert cos >= 0.99, f"{precision} image-gradient cosine {cos:.4f} < 0.99"
    # and the CLIP weights stay frozen: no weight gradients were computed
    assert all(p.grad is None for p in b16.model.parameters())


@pytest.mark.parametrize("attention", ["eager", "sdpa"])
def test_class_token_only_last_layer_is_the_same_function(wide_clip_dir, attention):
    guide = load_clip(str(wide_clip_dir), "cpu", "float32", attention=attention)
    images = torch.rand(3, 3, 224, 224, generator=torch.Generator().manual_seed(3))
    g = torch.randn(3, guide.model.config.projection_dim,
                    generator=torch.Generator().manual_seed(4))
    out, grads = [], []
    for cls_only in (True, False):
        guide.cls_only_last_layer = cls_only
        x = images.clone().requires_grad_(True)
        emb = guide.encode_images(x)
        emb.backward(g)
        out.append(emb.detach())
        grads.append(x.grad)
    torch.testing.assert_close(out[0], out[1], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(grads[0], grads[1], atol=1e-6, rtol=1e-4)
    # the library's own forward agrees too (patch embedding as a convolution, whole encoder)
    with torch.no_grad():
        vm = guide.model.vision_model
        lib = guide.model.visual_projection(vm(pixel_values=guide.normalize(images)).pooler_output)
    torch.testing.assert_close(out[0], lib, atol=1e-5, rtol=1e-5)


def test_eager_attention_matches_default(wide_clip_dir):
    a = load_clip(str(wide_clip_dir), "cpu", "float32", attention="eager")
    b = load_clip(str(wide_clip_dir), "cpu", "float32", attention="sdpa")
    x = torch.rand(2, 3, 224, 224, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        torch.testing.assert_close(a.encode_images(x), b.encode_images(x), atol=1e-4, rtol=1e-4)


def test_fused_augmentation_matches_kornia_modules(tiny_clip):
    x = torch.rand(5, 3, 224, 224, generator=torch.Generator().manual_seed(2))
    kornia_aug = ClipAugment(tiny_clip, (0.6, 0.9), 0.8, 0.5, fused=False)
    fused = ClipAugment(tiny_clip, (0.6, 0.9), 0.8, 0.5)
    torch.manual_seed(7)
    ref = [kornia_aug(x) for _ in range(8)]
    torch.manual_seed(7)
    out = [fused(x) for _ in range(8)]
    for r, o in zip(ref, out):      # same draws, same function (to float rounding)
        torch.testing.assert_close(o, r, atol=2e-3, rtol=0)


def test_hit_fragments_render_the_same_image_and_gradient(small_room):
    from lasst.pipeline import normalize_vertices
    from lasst.views import lasst_cameras

    unit, _, _ = normalize_vertices(small_room.vertices)
    ctx = RenderContext(unit, small_room.faces)
    cams = lasst_cameras(np.array([0.3, 1.2]), np.array([0.5, 2.0]), np.array([1.0, 2.5]),
                         np.zeros(3), np.pi / 3, 48)
    full, hits = rasterize(ctx, cams), rasterize_hits(ctx, cams)
    assert hits.pixel is not None           # the view from outside the room misses pixels
    colors = torch.rand(len(unit), 3, requires_grad=True)
    g = torch.rand(2, 48, 48, 3)
    grads = []
    images = []
    for frags in (full, hits, HitFragments.concat([hits.select([0]), hits.select([1])])):
        colors.grad = None
        img = interpolate(colors, frags, (0.1, 0.1, 0.1))
        img.backward(g)
        images.append(img.detach())
        grads.append(colors.grad.clone())
    # the dense reference: gather all three vertices of every pixel, blend, mask
    colors.grad = None
    gathered = colors[full.vertex_ids.reshape(-1)].reshape(2, 48, 48, 3, 3)
    dense = torch.where(full.hit.unsqueeze(-1), (full.bary.unsqueeze(-1) * gathered).sum(-2),
                        torch.tensor([0.1, 0.1, 0.1]))
    dense.backward(g)
    for img, grad in zip(images, grads):
        torch.testing.assert_close(img, dense.detach(), atol=1e-6, rtol=0)
        torch.testing.assert_close(grad, colors.grad, atol=1e-5, rtol=1e-5)


def test_encoded_forward_is_the_same_function():
    net = VCDN(num_frequencies=16, width=32, depth=2, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        net.color_head[-1].weight.normal_()
    net.set_step(3, 20)                      # some bands half open
    x = torch.rand(40, 3) * 2 - 1
    torch.testing.assert_close(net.forward_encoded(net.encode(x)), net(x))
    torch.testing.assert_close(torch.tanh(net.color_head(net.hidden(net.encode(x)))) / 2, net(x))


def test_render_ahead_is_exact_and_view_pool_runs(small_room, tiny_clip):
    from lasst.pipeline import stylize
    from lasst.settings import StylizeSettings

    small = dict(iterations=3, image_size=64, max_views=10, search_candidates=40,
                 search_image_size=32, score_views=3, fourier_features=32, mlp_width=64)
    runs = [stylize(small_room, {"floor": "wooden floor"}, StylizeSettings(**small, **kw),
                    tiny_clip) for kw in ({}, {"render_ahead": False}, {"view_pool": 12},
                                          {"render_threads": 3})]
    np.testing.assert_allclose(runs[0].colors, runs[1].colors, atol=1e-5)
    # three casts in flight: the same views in the same order
    np.testing.assert_allclose(runs[3].colors, runs[1].colors, atol=1e-5)
    assert [c.views for c in runs[3].categories] == [c.views for c in runs[1].categories]
    floor = small_room.labels == 2
    assert np.array_equal(runs[2].colors[~floor], small_room.colors[~floor])
    assert np.abs(runs[2].colors[floor] - small_room.colors[floor]).max() > 1e-4


def test_bf16_vcdn_gradient_matches_float32():
    """The VCDN under bfloat16 autocast (mlp_precision): the paper's network shape, part-way
    through progressive encoding, with a non-zero colour head (as after the first steps)."""
    gen = torch.Generator().manual_seed(5)
    net = VCDN(256, 5.0, 256, 4, True, generator=gen)
    with torch.no_grad():
        net.color_head[-1].weight.normal_(0, 0.02, generator=gen)
    net.set_step(150, 700)
    encoded = net.encode(torch.rand(4000, 3, generator=gen) * 2 - 1)
    upstream = torch.randn(4000, 3, generator=gen)
    outputs, grads = [], []
    for bf16 in (False, True):
        net.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            residual = net.forward_encoded(encoded.bfloat16() if bf16 else encoded)
        (residual.float() * upstream).sum().backward()
        outputs.append(residual.detach().float())
        grads.append({n: p.grad.flatten().clone() for n, p in net.named_parameters()})
    # colours within a small fraction of one 8-bit step
    assert (outputs[1] - outputs[0]).abs().max() < 0.5 / 255
    for name, g32 in grads[0].items():
        cos = float(F.cosine_similarity(g32, grads[1][name], dim=0))
        assert cos >= 0.99, f"{name}: bf16 gradient cosine {cos:.4f} < 0.99"


def test_auto_precision_is_float16_on_cuda_as_openais_loader():
    from lasst.clip import auto_precision, bf16_is_fast

    assert auto_precision(torch.device("cuda")) == "float16"
    cpu = torch.device("cpu")
    assert auto_precision(cpu) == ("bfloat16" if bf16_is_fast(cpu) else "float32")
    with pytest.raises(ValueError, match="float16"):
        StylizeSettings(precision="half")
    assert StylizeSettings(precision="float16").precision == "float16"
    with pytest.raises(ValueError, match="mlp_precision"):
        StylizeSettings(mlp_precision="float16")


def test_text_tower_runs_in_float16_under_precision_float16(tiny_clip_dir):
    """As OpenAI's loader keeps the whole model in float16 on CUDA: the text embedding is the
    text tower's under float16 autocast, not its float32 one."""
    half = load_clip(str(tiny_clip_dir), device="cpu", precision="float16")
    full = load_clip(str(tiny_clip_dir), device="cpu", precision="float32")
    texts = ["a room with wooden floor", "human face"]
    tok = full.tokenizer(texts, padding=True, return_tensors="pt")
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.float16):
        out = full.model.text_model(input_ids=tok["input_ids"],
                                    attention_mask=tok["attention_mask"])
        expected = full.model.text_projection(out.pooler_output).float()
    got = half.encode_text(texts)
    assert torch.equal(got, expected)
    assert not torch.equal(got, full.encode_text(texts))     # float16 rounding is visible
    # bfloat16 has no released counterpart: its text tower stays float32
    bf16 = load_clip(str(tiny_clip_dir), device="cpu", precision="bfloat16")
    assert torch.equal(bf16.encode_text(texts), full.encode_text(texts))


@pytest.mark.parametrize("capability,fast", [((7, 0), False), ((7, 5), False), ((8, 0), True),
                                             ((9, 0), True)])
def test_bf16_is_fast_on_cuda_from_compute_capability_8(monkeypatch, capability, fast):
    """A V100 (7.0) reports bf16 as supported (emulated, slow); only 8.0 on has it in tensor
    cores. No GPU here: torch's two CUDA queries answer as such a GPU would."""
    from lasst.clip import bf16_is_fast

    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda *a, **k: capability)
    assert bf16_is_fast(torch.device("cuda")) is fast


def test_pipeline_runs_every_dtype_boundary_of_the_cuda_path(small_room, tiny_clip_dir):
    """The CUDA default, on CPU: CLIP in float16 (image tower stored in float16, text tower
    under float16), the VCDN under bfloat16 autocast; a few iterations through every stage."""
    from lasst.pipeline import stylize

    settings = StylizeSettings(iterations=3, image_size=64, search_image_size=32, score_views=2,
                               fourier_features=32, mlp_width=64, max_views=8,
                               search_candidates=40, mlp_precision="bfloat16", lr=0.01)
    prompts = {"floor": "wooden floor", "bed": "red bed"}
    half = stylize(small_room, prompts, settings, load_clip(str(tiny_clip_dir), device="cpu",
                                                           precision="float16"))
    full = stylize(small_room, prompts, settings.replace(mlp_precision="float32"),
                   load_clip(str(tiny_clip_dir), device="cpu", precision="float32"))
    assert (half.precision, half.mlp_precision) == ("float16", "bfloat16")
    styled = np.isin(small_room.labels, [c.id for c in half.categories])
    assert np.isfinite(half.colors).all() and half.colors.min() >= 0 and half.colors.max() <= 1
    assert np.abs(half.colors[styled] - small_room.colors[styled]).max() > 1e-3
    assert np.array_equal(half.colors[~styled], small_room.colors[~styled])
    for c in half.categories:
        assert all(np.isfinite(v) for v in c.final_losses.values())
        assert np.isfinite(c.clip_score) and np.isfinite(c.clip_score_train)
    # the same views, and colours close to float32's: rounding, not a different run
    assert [c.views for c in half.categories] == [c.views for c in full.categories]
    assert np.abs(half.colors - full.colors).max() < 0.05
