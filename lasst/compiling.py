"""Compiled kernels for an iteration's two heavy stages, CLIP's image tower and the VCDN, each
forward and backward: `torch.compile` (inductor) fuses the layer norms, GELU, softmax,
residual adds, bias, ReLU and the bf16 casts between them into generated C++ loops on a CPU
(Triton kernels on CUDA, where the fixed-shape CLIP call also runs as a CUDA graph).

Compiled once per machine and once per process: inductor's artefacts are cached on disk
(`cache_directory()`, `~/.cache/lasst/inductor` unless TORCHINDUCTOR_CACHE_DIR names one), so a
later process loads them instead of compiling; within a process the compiled functions take
the model as an argument, so every later job, and every copy of a model of the same shape,
reuses them (`_READY` remembers which shapes have been compiled). A machine without a C++
compiler (or Triton on CUDA), or where compiling fails, runs the eager path and says so once.
"""

from __future__ import annotations

import getpass
import os
import re
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch

from .clip import _HALF_TYPES, ClipGuide, clip_image_flops, projected_images
from .settings import StylizeSettings
from .vcdn import VCDN

#: `compile="auto"` compiles for models whose image tower costs at least this many GFLOP per
#: iteration (ViT-B/32: about 170; the tiny test models: a thousandth): below it compiling
#: costs more than the fused kernels ever save.
AUTO_MIN_CLIP_GFLOP = 20.0
#: Vertices of the VCDN's compile-time warm-up; the vertex count stays symbolic in the graph.
_WARMUP_VERTICES = 4096

_LOCK = threading.Lock()
#: (stage, model id, dtype, shape, device) of every compiled shape in this process.
_READY: dict[tuple, float] = {}
_ANNOUNCED: set[str] = set()
#: Why compiling failed in this process, by shape: later jobs go eager without retrying.
_FAILED: dict[tuple, str] = {}
_FUNCTIONS: dict[tuple, Callable] = {}


def _inductor_default_cache() -> str:
    # inductor's own default (its runtime module spells the same rule)
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = f"uid_{os.getuid()}"
    return os.path.join(tempfile.gettempdir(), "torchinductor_" + re.sub(r'[\\/:*?"<>|]', "_",
                                                                         user))


def cache_directory() -> Path:
    """Where inductor keeps its compiled kernels and graphs for this machine: the directory
    TORCHINDUCTOR_CACHE_DIR names, else `~/.cache/lasst/inductor` (inductor's own default is
    a temporary directory, emptied on reboot)."""
    named = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    # inductor writes its default into the variable once it has looked it up
    if named and os.path.abspath(named) != os.path.abspath(_inductor_default_cache()):
        return Path(named)
    return Path.home() / ".cache" / "lasst" / "inductor"


def _configure_cache() -> None:
    # read by inductor whenever it looks up or stores a graph, so setting it here suffices
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(cache_directory())


def _cxx() -> str:
    return os.environ.get("CXX", "g++")


def compiler_problem(device: torch.device) -> str | None:
    """Why compiled kernels cannot be built on `device` (None when they can)."""
    if device.type == "cuda":
        try:
            import triton  # noqa: F401
        except ImportError:
            return "Triton, which compiles CUDA kernels, is not installed"
        return None
    if device.type != "cpu":
        return f"no compiled kernels for device {device.type}"
    _configure_cache()
    cxx = _cxx()
    try:
        # what inductor itself checks before it builds anything
        subprocess.run([cxx, "--version"], check=True, capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return f"no working C++ compiler ({cxx!r} does not run; install g++ or set CXX)"
    return None


def compile_options(device: torch.device, fixed_shape: bool) -> dict:
    """torch.compile's options: on CUDA a fixed-shape call runs as a CUDA graph
    ("reduce-overhead"), which removes the launch cost of its hundreds of small kernels."""
    options: dict = {"dynamic": not fixed_shape, "fullgraph": False}
    if device.type == "cuda" and fixed_shape:
        options["mode"] = "reduce-overhead"
    else:
        # inductor's settings for this compile: the compiler CXX names now, the disk cache
        options["options"] = {"cpp.cxx": (None, _cxx()), "fx_graph_cache": True}
    return options


def _compiled(name: str, fn: Callable, device: torch.device, fixed_shape: bool) -> Callable:
    key = (name, device.type, fixed_shape, _cxx())
    if key not in _FUNCTIONS:
        _FUNCTIONS[key] = torch.compile(fn, **compile_options(device, fixed_shape))
    return _FUNCTIONS[key]


def _vcdn_residual(net: VCDN, encoded: torch.Tensor) -> torch.Tensor:
    return net.forward_encoded(encoded)


def compiled_vcdn(device: torch.device) -> Callable[[VCDN, torch.Tensor], torch.Tensor]:
    """`net.forward_encoded(encoded)`, compiled (on its first call) for the optimisation's
    calls, with gradients; the vertex count is symbolic and the network an argument, so one
    graph serves every category. Calls without gradients (the final colours) run eager
    rather than compile a second graph for one call per category."""
    fn = _compiled("vcdn", _vcdn_residual, device, fixed_shape=False)

    def residual(net: VCDN, encoded: torch.Tensor) -> torch.Tensor:
        return (fn if torch.is_grad_enabled() else _vcdn_residual)(net, encoded)

    return residual


class CompiledTower:
    """The compiled CLIP image tower for one input shape (ClipGuide.encode_images calls it for
    that shape with gradients on, and the eager tower otherwise)."""

    def __init__(self, fn: Callable, shape: tuple[int, ...]) -> None:
        self.fn, self.shape = fn, shape

    def __call__(self, model, x, cls_only_last_layer, half):
        return self.fn(model, x, cls_only_last_layer, half)


@dataclass
class Kernels:
    """What a run computes its CLIP and VCDN stages with.

    mode: "compiled" (compiled in this call, `compile_seconds` spent), "cached" (compiled
    earlier in this process: no time spent), "eager" (`reason` says why).
    """

    mode: str
    vcdn: Callable[[VCDN, torch.Tensor], torch.Tensor] = _vcdn_residual
    compile_seconds: float = 0.0
    reason: str = ""

    @property
    def compiled(self) -> bool:
        return self.mode in ("compiled", "cached")


EAGER = Kernels("eager", reason="compile=off")


def wanted(clip: ClipGuide, settings: StylizeSettings) -> tuple[bool, str]:
    """Whether the settings ask for compiled kernels, and if not why."""
    if settings.compile == "off":
        return False, "compile=off"
    if settings.compile == "auto":
        gflop = clip_image_flops(clip, settings.n_views * settings.n_augs) / 1e9
        if gflop < AUTO_MIN_CLIP_GFLOP:
            return False, (f"compile=auto and this CLIP's tower is small ({gflop:.2f} GFLOP "
                           f"per iteration)")
    return True, ""


def _keys(clip: ClipGuide, settings: StylizeSettings, mlp_bf16: bool) -> tuple[tuple, tuple]:
    shape = (settings.n_views * settings.n_augs, 3, clip.image_size, clip.image_size)
    tower = ("clip", clip.model_id, clip.precision, str(clip.device), shape,
             clip.cls_only_last_layer)
    vcdn = ("vcdn", settings.fourier_features, settings.mlp_width, settings.mlp_depth,
            settings.progressive_encoding, mlp_bf16, str(clip.device))
    return tower, vcdn


def pending(clip: ClipGuide, settings: StylizeSettings, mlp_bf16: bool) -> bool:
    """True when `prepare_kernels` would compile (a run announces a "compiling" phase)."""
    if not wanted(clip, settings)[0] or compiler_problem(clip.device) is not None:
        return False
    keys = _keys(clip, settings, mlp_bf16)
    return not any(k in _FAILED for k in keys) and any(k not in _READY for k in keys)


def _announce_once(message: str, log: Callable[[str], None]) -> None:
    if message not in _ANNOUNCED:
        _ANNOUNCED.add(message)
        log(message)


def _warm_tower(fn: Callable, clip: ClipGuide, shape: tuple[int, ...]) -> None:
    x = torch.rand(shape, device=clip.device, requires_grad=True)
    fn(clip.model, x, clip.cls_only_last_layer, _HALF_TYPES.get(clip.precision)).sum().backward()


def _warm_vcdn(fn: Callable, settings: StylizeSettings, device: torch.device,
               mlp_bf16: bool) -> None:
    s = settings
    with torch.random.fork_rng(devices=[]):
        net = VCDN(s.fourier_features, s.fourier_sigma, s.mlp_width, s.mlp_depth,
                   s.progressive_encoding, schedule=s.progressive_schedule).to(device)
        points = torch.rand(_WARMUP_VERTICES, 3, device=device) * 2 - 1
    encoded = net.encode(points)
    if mlp_bf16:
        encoded = encoded.to(torch.bfloat16)
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=mlp_bf16)
    with autocast:
        residual = fn(net, encoded)
    residual.float().sum().backward()


def prepare_kernels(clip: ClipGuide, settings: StylizeSettings, mlp_bf16: bool,
                    log: Callable[[str], None] | None = None) -> Kernels:
    """Compile (or find compiled) CLIP's image tower for this run's batch shape and the VCDN
    for its architecture, and attach the tower to `clip`; falls back to eager kernels, saying
    why once per process, when there is no compiler or compiling fails."""
    log = log or (lambda msg: None)
    yes, why = wanted(clip, settings)
    if not yes:
        clip.compiled_tower = None
        return Kernels("eager", reason=why)
    problem = compiler_problem(clip.device)
    what = "this GPU" if clip.device.type == "cuda" else "this CPU"
    if problem is not None:
        _announce_once(f"running CLIP and the VCDN uncompiled (eager): {problem}", log)
        clip.compiled_tower = None
        return Kernels("eager", reason=problem)
    tower_key, vcdn_key = _keys(clip, settings, mlp_bf16)
    shape = tower_key[4]
    tower_fn = _compiled("clip", projected_images, clip.device, fixed_shape=True)
    vcdn_fn = compiled_vcdn(clip.device)
    with _LOCK:
        failed = _FAILED.get(tower_key) or _FAILED.get(vcdn_key)
        if failed:
            clip.compiled_tower = None
            return Kernels("eager", reason=failed)
        todo = [k for k in (tower_key, vcdn_key) if k not in _READY]
        if not todo:
            clip.compiled_tower = CompiledTower(tower_fn, shape)
            return Kernels("cached", vcdn=vcdn_fn)
        log(f"compiling CLIP and the VCDN for {what}, once (kept in {cache_directory()}; "
            f"later jobs and runs reuse it)")
        start = time.perf_counter()
        try:
            with torch.enable_grad():
                if tower_key in todo:
                    _warm_tower(tower_fn, clip, shape)
                    _READY[tower_key] = time.perf_counter() - start
                if vcdn_key in todo:
                    _warm_vcdn(vcdn_fn, settings, clip.device, mlp_bf16)
                    _READY[vcdn_key] = time.perf_counter() - start
        except Exception as exc:  # inductor raises many kinds; any of them means "run eager"
            first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
            reason = f"compiling failed ({type(exc).__name__}: {first})"
            _FAILED.update({k: reason for k in todo})
            _announce_once(f"running CLIP and the VCDN uncompiled (eager): {reason}", log)
            clip.compiled_tower = None
            return Kernels("eager", reason=reason)
        seconds = time.perf_counter() - start
    log(f"compiling CLIP for {what}, once: {seconds:.0f} s")
    clip.compiled_tower = CompiledTower(tower_fn, shape)
    return Kernels("compiled", vcdn=vcdn_fn, compile_seconds=seconds)


def forget_compiled() -> None:
    """Drop this process's record of compiled shapes and announcements (the disk cache stays)."""
    with _LOCK:
        _READY.clear()
        _ANNOUNCED.clear()
        _FAILED.clear()
        _FUNCTIONS.clear()
    torch.compiler.reset()
