"""The compiled kernels (lasst.compiling): CLIP's image tower and the VCDN compiled with
torch.compile compute what the eager path computes (image-gradient cosine >= 0.99, losses and
colours within the precision tests' tolerances), a second job in the process reuses them
without compiling, and without a working C++ compiler the run goes on eager and says so once.

The models are tiny (one layer of width 32, a VCDN of width 32) so that a cold compile takes
seconds; the compiled graphs do not depend on the width."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from lasst import compiling
from lasst.clip import load_clip
from lasst.losses import semantic_loss
from lasst.settings import StylizeSettings
from lasst.testing import save_clip_sized
from lasst.vcdn import VCDN

SMALL = dict(n_views=5, n_augs=2, fourier_features=16, mlp_width=32, mlp_depth=1,
             image_size=64, compile="on")


@pytest.fixture(scope="module")
def one_layer_clip_dir(tmp_path_factory):
    return save_clip_sized(tmp_path_factory.mktemp("clip1"), hidden=32, layers=1, heads=2,
                           projection_dim=16, image_size=64)


@pytest.fixture(autouse=True, scope="module")
def inductor_cache(tmp_path_factory):
    # beside pytest's numbered temporary directories, so later sessions find it warm
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TORCHINDUCTOR_CACHE_DIR",
                  str(tmp_path_factory.getbasetemp().parent / "lasst-inductor"))
        yield


@pytest.fixture
def fresh_process_state():
    compiling.forget_compiled()
    yield
    compiling.forget_compiled()


def _image_gradient_and_loss(guide, images, target):
    x = images.clone().requires_grad_(True)
    emb = guide.encode_images(x, normalized=True).view(2, 5, -1)
    loss = semantic_loss(emb[0], target) + semantic_loss(emb[1], target)
    loss.backward()
    return x.grad.flatten(), float(loss.detach())


def _vcdn_outputs(kernels, net, encoded, upstream, bf16):
    net.zero_grad()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        residual = kernels.vcdn(net, encoded)
    (residual.float() * upstream).sum().backward()
    return residual.detach().float(), {n: p.grad.flatten().clone()
                                       for n, p in net.named_parameters()}


def test_compiled_vcdn_agrees_with_eager(fresh_process_state):
    gen = torch.Generator().manual_seed(5)
    vcdn = compiling.compiled_vcdn(torch.device("cpu"))
    compiled = compiling.Kernels("compiled", vcdn=vcdn)
    for bf16 in (True, False):
        graphs = None
        for vertices in (3001, 2000):       # two categories: new weights, another vertex count
            net = VCDN(16, 5.0, 32, 1, True, generator=gen)
            with torch.no_grad():
                net.color_head[-1].weight.normal_(0, 0.02, generator=gen)
            net.set_step(150, 700)
            encoded = net.encode(torch.rand(vertices, 3, generator=gen) * 2 - 1)
            encoded = encoded.bfloat16() if bf16 else encoded
            if graphs is None:
                torch._dynamo.mark_dynamic(encoded, 0)
            upstream = torch.randn(vertices, 3, generator=gen)
            out_c, grads_c = _vcdn_outputs(compiled, net, encoded, upstream, bf16)
            out_e, grads_e = _vcdn_outputs(compiling.EAGER, net, encoded, upstream, bf16)
            if graphs is None:
                graphs = torch_dynamo_graphs()
            assert torch_dynamo_graphs() == graphs, "a new VCDN or vertex count recompiled"
            # colours within the precision tests' tolerance, gradients pointing the same way
            assert (out_c - out_e).abs().max() < 0.5 / 255
            for name, g in grads_e.items():
                cos = float(F.cosine_similarity(g, grads_c[name], dim=0))
                assert cos >= 0.995, (name, bf16, cos)


@pytest.mark.slow
def test_compiled_clip_tower_agrees_with_eager(one_layer_clip_dir, fresh_process_state):
    guide = load_clip(str(one_layer_clip_dir), "cpu", "auto")
    settings = StylizeSettings(**SMALL)
    bf16 = guide.precision == "bfloat16"
    logs: list[str] = []
    kernels = compiling.prepare_kernels(guide, settings, bf16, logs.append)
    assert kernels.mode == "compiled", kernels.reason
    assert kernels.compile_seconds > 0
    assert any(line.startswith("compiling CLIP for this CPU, once: ") for line in logs), logs
    assert compiling.prepare_kernels(guide, settings, bf16, logs.append).mode == "cached"

    gen = torch.Generator().manual_seed(0)
    low = torch.rand(10, 3, 8, 8, generator=gen)
    images = F.interpolate(low, size=(64, 64), mode="bilinear", align_corners=False)
    target = torch.randn(guide.model.config.projection_dim, generator=gen)
    tower = guide.compiled_tower
    compiled_grad, compiled_loss = _image_gradient_and_loss(guide, images, target)
    guide.compiled_tower = None
    eager_grad, eager_loss = _image_gradient_and_loss(guide, images, target)
    guide.compiled_tower = tower
    cos = float(F.cosine_similarity(compiled_grad, eager_grad, dim=0))
    assert cos >= 0.99, f"compiled image-gradient cosine {cos:.4f} < 0.99"
    assert abs(compiled_loss - eager_loss) < 2e-3, (compiled_loss, eager_loss)


def torch_dynamo_graphs() -> int:
    return torch._dynamo.utils.counters["stats"]["unique_graphs"]


@pytest.mark.slow
def test_second_job_in_the_process_does_not_compile(one_layer_clip_dir, small_room, tmp_path):
    from lasst.pipeline import run_to_directory

    settings = StylizeSettings(**SMALL, iterations=2, seed=1, threads=1, max_views=6,
                               min_views=3, search_candidates=30, score_views=3)
    runs = []
    for job in range(2):
        # each job loads its own copy of the model, as a worker that reloads it would
        guide = load_clip(str(one_layer_clip_dir), "cpu", "auto")
        phases: list[str] = []
        logs: list[str] = []
        graphs = torch_dynamo_graphs()
        run_to_directory(small_room, {"floor": "wooden floor"}, settings, guide,
                         tmp_path / f"job{job}", log=logs.append,
                         progress=lambda ev, seen=phases: seen.append(ev.phase)
                         if ev.starts_phase else None)
        runs.append((phases, logs, torch_dynamo_graphs() - graphs, guide))
    (_, _, _, first_guide), (phases, logs, new_graphs, guide) = runs
    assert first_guide.compiled_tower is not None
    assert "compiling" not in phases and phases[:2] == ["loading", "searching views"], phases
    assert not any(line.startswith("compiling") for line in logs), logs
    assert new_graphs == 0, f"the second job compiled {new_graphs} graphs"
    assert guide.compiled_tower is not None


def test_without_a_compiler_the_run_is_eager_and_says_so_once(
        one_layer_clip_dir, small_room, tmp_path, monkeypatch, fresh_process_state):
    from lasst.pipeline import run_to_directory

    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler" / "g++"))
    guide = load_clip(str(one_layer_clip_dir), "cpu", "auto")
    settings = StylizeSettings(**SMALL, iterations=2, seed=1, threads=1, max_views=6,
                               min_views=3, search_candidates=30, score_views=3)
    logs: list[str] = []
    phases: list[str] = []
    for job in range(2):
        run_to_directory(small_room, {"floor": "wooden floor"}, settings, guide,
                         tmp_path / f"job{job}", log=logs.append,
                         progress=lambda ev: phases.append(ev.phase) if ev.starts_phase else None)
    eager = [line for line in logs if "uncompiled (eager)" in line]
    assert len(eager) == 1 and "C++ compiler" in eager[0], logs
    assert "compiling" not in phases
    assert guide.compiled_tower is None
    assert (tmp_path / "job1" / "report.json").is_file()


def test_a_failing_compiler_falls_back_to_eager(one_layer_clip_dir, tmp_path, monkeypatch,
                                                fresh_process_state):
    # `true` answers --version but writes no library: inductor's build fails for real
    monkeypatch.setenv("CXX", "true")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    guide = load_clip(str(one_layer_clip_dir), "cpu", "auto")
    logs: list[str] = []
    kernels = compiling.prepare_kernels(guide, StylizeSettings(**SMALL), False, logs.append)
    assert kernels.mode == "eager" and kernels.reason.startswith("compiling failed"), kernels
    assert guide.compiled_tower is None
    assert [line for line in logs if "uncompiled (eager)" in line], logs
    # a later job neither tries again nor says it again
    assert compiling.prepare_kernels(guide, StylizeSettings(**SMALL), False,
                                     logs.append).reason == kernels.reason
    assert not compiling.pending(guide, StylizeSettings(**SMALL), False)
    assert len([line for line in logs if "uncompiled (eager)" in line]) == 1, logs
    x = torch.rand(10, 3, 64, 64, requires_grad=True)
    guide.encode_images(x).sum().backward()      # the eager tower still runs
    assert x.grad is not None


def test_auto_compiles_real_sized_models_only(tiny_clip):
    assert compiling.wanted(tiny_clip, StylizeSettings())[0] is False
    assert compiling.wanted(tiny_clip, StylizeSettings(compile="on")) == (True, "")
    assert compiling.wanted(tiny_clip, StylizeSettings(compile="off")) == (False, "compile=off")


def test_cuda_runs_the_fixed_shape_tower_as_a_cuda_graph():
    cuda, cpu = torch.device("cuda"), torch.device("cpu")
    assert compiling.compile_options(cuda, fixed_shape=True)["mode"] == "reduce-overhead"
    assert "mode" not in compiling.compile_options(cuda, fixed_shape=False)
    assert "mode" not in compiling.compile_options(cpu, fixed_shape=True)
    try:
        import triton  # noqa: F401
        assert compiling.compiler_problem(cuda) is None
    except ImportError:
        assert "Triton" in compiling.compiler_problem(cuda)


def test_the_disk_cache_outlives_a_reboot(monkeypatch, tmp_path):
    from torch._inductor.runtime.cache_dir_utils import default_cache_dir

    home = tmp_path / "home"
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    assert compiling.cache_directory() == home / ".cache" / "lasst" / "inductor"
    # inductor's temporary default, written into the variable once looked up, is not kept
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", default_cache_dir())
    assert compiling.cache_directory() == home / ".cache" / "lasst" / "inductor"
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "chosen"))
    assert compiling.cache_directory() == tmp_path / "chosen"
