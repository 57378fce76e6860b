"""Settings of one stylisation run.

`StylizeSettings` is the single typed record of every knob of a run; its defaults are the
numbers of the authors' released run script (see docs/method.md). It is saved with every result
(`report.json`), so a run can be replayed from it. Its fields are of two kinds:

* the method's settings (`MethodSettings`, `settings.method`): what a row of the paper's tables
  varies; they decide what a run computes;
* the run settings (`RunSettings`, `settings.run`, fields marked ``run=True``): how this machine
  executes it (device, threads, precision, render-ahead, batching), chosen per machine.

Both are views of the one flat record: `StylizeSettings(iterations=..., device=...)`, flat
attributes, TOML files and command-line flags stay flat.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

SAMPLING_CHOICES = ("lasst", "text2mesh")
MASK_CHOICES = ("gt", "predicted", "none")
REGULARIZATION_CHOICES = ("hsv", "rgb", "none")
PRECISION_CHOICES = ("auto", "float32", "bfloat16", "float16")
MLP_PRECISION_CHOICES = ("auto", "float32", "bfloat16")
COMPILE_CHOICES = ("auto", "on", "off")
RATIO_MODE_CHOICES = ("alone", "visible")
SEARCH_FOV_CHOICES = ("released", "folded", "training")
SECOND_CROP_SCHEDULE_CHOICES = ("anneal", "fixed", "range")
CATEGORY_MODE_CHOICES = ("independent", "in_turn")
CULL_RULE_CHOICES = ("face", "ray")
CATEGORY_FACES_CHOICES = ("all", "majority")
TRAIN_SCORE_CHOICES = ("first_batch", "all_batches")
TEXT2MESH_UP_CHOICES = ("y", "z")
PROGRESSIVE_SCHEDULE_CHOICES = ("released", "half_run")
BAND_ORDER_CHOICES = ("random", "frequency")
HSV_INPUT_CHOICES = ("shifted", "plain")
TEXT2MESH_FRONT_CHOICES = ("x", "z")
LOOK_AT_CHOICES = ("scene", "category")
COLOR_SPACE_CHOICES = ("vertex", "texture")
SEARCH_BOUNDS_CHOICES = ("independent", "carry_over")
TOO_FEW_VIEWS_CHOICES = ("skip", "fail")
FINAL_COLORS_CHOICES = ("last_forward", "after_last_step")

DEFAULT_FORBIDDEN = ("human face", "English alphabet", "lighting", "human")


def _opt(default: Any, help: str, choices: tuple[str, ...] | None = None, *,
         min: float | None = None, max: float | None = None, max_length: int | None = None,
         max_items: int | None = None, run: bool = False, **kw: Any) -> Any:
    """A field with its help, its choices and its bounds (``min``/``max`` for a number or each
    item of a tuple, ``max_length`` of a string or of each string item, ``max_items`` of a
    tuple). The bounds keep a run inside a worker's memory and time: the job service refuses a
    job outside them and checks them again before it runs (``__post_init__``). ``run``: a run
    setting (how a machine executes the run), not one of the method's."""
    meta: dict[str, Any] = {"help": help, "run": run}
    if choices is not None:
        meta["choices"] = choices
    for key, bound in (("min", min), ("max", max), ("max_length", max_length),
                       ("max_items", max_items)):
        if bound is not None:
            meta[key] = bound
    if isinstance(default, (list, tuple)):
        return field(default=tuple(default), metadata=meta, **kw)
    return field(default=default, metadata=meta, **kw)



def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The TOML file's table; ValueError naming `what` ("config file") when it is missing or
    not TOML."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"{what} not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {path} is not valid TOML: {exc}") from None


def _short(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


#: Python's format fields: ``{}``, ``{0}``, ``{name}``, ``{:>3}`` ...; ``{{`` and ``}}`` escape.
_FORMAT_FIELD = re.compile(r"\{\{|\}\}|\{[^{}]*\}|[{}]")


def check_bounds(f: Any, value: Any) -> None:
    """``ValueError`` naming the setting and its range when ``value`` is outside ``f``'s bounds."""
    meta = f.metadata
    lo, hi = meta.get("min"), meta.get("max")
    items = value if isinstance(value, tuple) else (value,)
    if "max_items" in meta and len(items) > meta["max_items"]:
        raise ValueError(f"{f.name} takes at most {meta['max_items']} items; got {len(items)}")
    for item in items:
        if lo is not None or hi is not None:
            ok = (isinstance(item, (int, float)) and not isinstance(item, bool)
                  and lo <= item <= hi)  # False for NaN
            if not ok:
                raise ValueError(f"{f.name} must be between {lo:g} and {hi:g}; got "
                                 f"{_short(value)}")
        if "max_length" in meta and isinstance(item, str) and len(item) > meta["max_length"]:
            raise ValueError(f"{f.name} must be at most {meta['max_length']} characters; got "
                             f"{len(item)}")


def check_text_template(template: str) -> None:
    """Exactly one ``{}`` (where the prompt goes) and no other format field."""
    found = [m.group() for m in _FORMAT_FIELD.finditer(template) if m.group() not in ("{{", "}}")]
    if found != ["{}"]:
        raise ValueError("text_template must contain '{}' exactly once and no other '{' or '}'; "
                         f"got {_short(template)}")


@dataclass(frozen=True)
class StylizeSettings:
    """Every setting of a LASST run. Frozen; build a changed copy with `replace(**changes)`."""

    # --- optimisation -------------------------------------------------------------------------
    iterations: int = _opt(700, "optimisation steps per category", min=1, max=100000)
    seed: int = _opt(0, "random seed; every random draw of a run comes from it",
        min=0, max=4294967295)
    lr: float = _opt(5e-4, "Adam learning rate", min=1e-08, max=10.0)
    lr_step: int = _opt(100, "StepLR period in iterations", min=1, max=1000000)
    lr_gamma: float = _opt(0.9, "StepLR decay factor", min=0.0, max=1.0)
    category_mode: str = _opt(
        "independent", "how the categories of one run relate: independent = each optimised "
        "from the input mesh (its renders show the other categories in their input colours) "
        "and the results combined at the end, as the released code; in_turn = each renders "
        "the room as the previous categories left it (the paper's wording)",
        CATEGORY_MODE_CHOICES)
    # --- ablation switches (the paper's Table 1) -----------------------------------------------
    sampling: str = _opt("lasst", "view sampling: lasst (category-aware) or text2mesh (blind)",
                         SAMPLING_CHOICES)
    mask: str = _opt("gt", "semantic mask: gt or predicted labels restrict styling to the "
                     "category; none frees every vertex (ablation)", MASK_CHOICES)
    regularization: str = _opt("hsv", "colour regulariser towards the input: hsv, rgb or none",
                               REGULARIZATION_CHOICES)
    hsv_weights: tuple[float, float, float] = _opt(
        (0.2 / 3, 0.2 / 3, 0.2 / 3),
        "weights of the hue, saturation and value terms; default = 0.2 x their average as in the "
        "released script; the paper's text uses 0.2,0.3,0.3", min=0.0, max=100.0)
    hsv_input: str = _opt("shifted", "what the HSV regulariser converts: shifted = HSV of "
                          "0.5*c + 0.5, as the released script (its converter expected colours "
                          "in [-1, 1]; halves the saturation and value terms), or plain = HSV "
                          "of c as the paper describes", HSV_INPUT_CHOICES)
    rgb_weight: float = _opt(0.2, "weight of the RGB L1 regulariser (regularization=rgb)",
        min=0.0, max=100.0)
    # --- CLIP guidance ----------------------------------------------------------------------------
    text_template: str = _opt("a room with {}", "template wrapped around each text prompt",
        max_length=200)
    forbidden: tuple[str, ...] = _opt(DEFAULT_FORBIDDEN,
                                      "negative prompts pushed away from (comma separated)",
        max_length=1000, max_items=32)
    forbidden_weight: float = _opt(0.1, "weight of the forbidden-prompt term", min=0.0, max=100.0)
    n_views: int = _opt(5, "views rendered per iteration", min=1, max=64)
    n_augs: int = _opt(2, "independent augmentation batches per iteration", min=1, max=32)
    crop_scale: tuple[float, float] = _opt((0.6, 0.9), "RandomResizedCrop scale range of the "
                                           "first augmentation batch (and of any beyond two)",
        min=0.01, max=1.0)
    second_crop_scale: tuple[float, float] = _opt(
        (0.6, 0.9), "lowest and highest RandomResizedCrop scale of the second augmentation "
        "batch (the released script's normmincrop, normmaxcrop); how they are used: "
        "second_crop_schedule", min=0.01, max=1.0)
    second_crop_schedule: str = _opt(
        "anneal", "second batch's crop scale: anneal = one scale that starts at the highest "
        "and drops by (highest - lowest)/iterations after every iteration (the released "
        "script); fixed = the highest all run; range = drawn in the range like batch 1",
        SECOND_CROP_SCHEDULE_CHOICES)
    perspective_p: float = _opt(0.8, "RandomPerspective probability", min=0.0, max=1.0)
    perspective_distortion: float = _opt(0.5, "RandomPerspective distortion scale",
        min=0.0, max=1.0)
    # --- network ----------------------------------------------------------------------------------
    fourier_sigma: float = _opt(5.0, "std of the Gaussian Fourier feature matrix B",
        min=0.0, max=1000.0)
    fourier_features: int = _opt(256, "number of Fourier frequencies", min=1, max=4096)
    progressive_encoding: bool = _opt(True, "switch frequency bands on gradually")
    progressive_schedule: str = _opt(
        "released", "how fast bands open: released = tau 2n/T steps per band (all 256 open by "
        "iteration ~187 of 700), half_run = all open at half the run (Text2Mesh's description)",
        PROGRESSIVE_SCHEDULE_CHOICES)
    band_order: str = _opt("random", "order in which bands open: random (the released code's "
                           "order, B as drawn) or frequency (lowest norm first)",
                           BAND_ORDER_CHOICES)
    mlp_width: int = _opt(256, "MLP width", min=1, max=4096)
    mlp_depth: int = _opt(4, "hidden ReLU layers of the MLP trunk", min=1, max=32)
    final_colors: str = _opt(
        "last_forward", "the colours a category ends with: last_forward = those of the last "
        "iteration's forward pass, before its optimiser step (the released export); "
        "after_last_step = one more forward pass after the loop", FINAL_COLORS_CHOICES)
    # --- rendering --------------------------------------------------------------------------------
    image_size: int = _opt(224, "render resolution (square)", min=1, max=1024)
    fov: float = _opt(math.pi / 3, "vertical field of view in radians", min=0.01, max=3.13)
    background: tuple[float, float, float] = _opt((0.1, 0.1, 0.1), "background RGB",
        min=0.0, max=1.0)
    cull_back_faces: bool = _opt(True, "draw each triangle only from the side its winding faces "
                                 "(the released renderer; real scans are single-sided with "
                                 "normals into the room); false draws both sides")
    cull_rule: str = _opt("face", "back-face test: face = one test per face and camera, the "
                          "sign of the face normal's z in camera coordinates (the released "
                          "renderer, Kaolin DIB-R); ray = per pixel, normal . ray >= 0",
                          CULL_RULE_CHOICES)
    color_space: str = _opt("vertex", "what the colour network styles: vertex = the mesh's "
                            "vertices (the paper); texture = the texels of a textured scan's "
                            "atlas, rendered through its UVs (beyond the paper; docs/method.md)",
                            COLOR_SPACE_CHOICES)
    texel_budget: int = _opt(65536, "color_space=texture: most texels of one category the network "
                             "styles; the category's charts are sampled at the atlas density "
                             "that fits, and the change is upsampled to the atlas",
                             min=256, max=4_000_000)
    # --- view sampling ----------------------------------------------------------------------------
    ratio_min: float = _opt(0.25, "lower bound of the category's pixel fraction for a kept view",
        min=0.0, max=1.0)
    category_faces: str = _opt("all", "faces of a category for its pixel fraction: all = all "
                               "three vertices carry its label (the released mask), majority "
                               "= two of three", CATEGORY_FACES_CHOICES)
    ratio_max: float = _opt(0.70, "upper bound of the category's pixel fraction for a kept view",
        min=0.0, max=1.0)
    ratio_mode: str = _opt("alone", "how the fraction is measured: alone (the category rendered "
                           "alone, as the released code) or visible (occlusion-aware: pixels "
                           "where the category is seen in the full room)", RATIO_MODE_CHOICES)
    max_views: int = _opt(100, "search attempts; each keeps the first candidate inside the "
                          "bounds, so at most this many views are kept", min=1, max=10000)
    min_views: int = _opt(5, "fewer kept views than this means the category cannot be styled",
        min=1, max=10000)
    search_candidates: int = _opt(1000, "candidates one attempt draws at most; only an attempt "
                                  "whose candidates all fail widens the bounds (0.01 per side)",
        min=1, max=100000)
    search_bounds: str = _opt(
        "independent", "pixel-fraction bounds across categories: independent = every category "
        "starts from ratio_min, ratio_max and a widened lower bound stops at 0 (the paper's "
        "description); carry_over = a category starts from the bounds the previous one widened "
        "to, neither bound held (the released code's in-place widening: past 0 views showing "
        "nothing of the category are kept)", SEARCH_BOUNDS_CHOICES)
    too_few_views: str = _opt(
        "skip", "a category with fewer than min_views views: skip = leave it unstyled, style "
        "the others and name it in the report (the released code), failing only when every "
        "category is skipped; fail = the whole run fails", TOO_FEW_VIEWS_CHOICES)
    search_batch: int = _opt(64, "candidates ray-cast together (speed only: the outcome is that "
                             "of drawing them one by one)", min=1, max=1024, run=True)
    search_fov: str = _opt("released", "field of view of candidate views: released = "
                           "pi/2 (1 - |N(0, pi/6)|) clamped to [0, pi] per candidate (a draw "
                           "past one unit gives 0, a view never kept); folded = the same "
                           "taken by magnitude; training = fov", SEARCH_FOV_CHOICES)
    search_image_size: int = _opt(64, "resolution at which candidate views' fractions are "
                                  "measured (selection only; renders for CLIP use image_size)",
        min=8, max=512)
    camera_distance: tuple[float, float] = _opt((1.0, 1.0), "range of the camera's distance from "
                                                "the centre (unit-ball coordinates)",
        min=0.01, max=100.0)
    look_at: str = _opt("scene", "what the camera looks at: scene centre or category centroid",
                        LOOK_AT_CHOICES)
    views_with_replacement: bool = _opt(True, "draw each iteration's n_views kept views with "
                                        "replacement (the released code); false: without, "
                                        "where enough views are kept")
    elev_jitter: float = _opt(0.01 * math.pi, "std of the per-iteration elevation jitter "
                              "(jittered elevation clamped to [0, pi] as released)",
        min=0.0, max=6.3)
    azim_jitter: float = _opt(0.1 * math.pi, "std of the per-iteration azimuth jitter",
        min=0.0, max=6.3)
    azim_clamp: bool = _opt(True, "clamp the jittered azimuth to [0, 2pi] as released; false "
                            "leaves it free (the same angle modulo 2pi)")
    text2mesh_radius: float = _opt(2.0, "camera radius of Text2Mesh sampling", min=0.01, max=100.0)
    text2mesh_std: float = _opt(8.0, "Text2Mesh sampling spread (elevation std pi/std, azimuth "
                                "std 2pi/std); 8 as in the released sampler", min=0.01, max=1000.0)
    text2mesh_front: str = _opt("x", "axis of Text2Mesh's front view: x (the released sampler: "
                                "eye (r cos e cos a, r sin e, r cos e sin a)) or z (front view "
                                "on +z)", TEXT2MESH_FRONT_CHOICES)
    text2mesh_up: str = _opt("y", "Text2Mesh sampling's up axis: y (the released sampler, "
                             "made for y-up objects: a z-up room comes out sideways) or z "
                             "(the same rig turned a quarter turn about x, up +z: z-up rooms "
                             "upright)",
                             TEXT2MESH_UP_CHOICES)
    # --- execution ---------------------------------------------------------------------------------
    device: str = _opt("auto", "torch device: auto, cpu, cuda, cuda:1, ...", max_length=64,
                       run=True)
    precision: str = _opt("auto", "CLIP precision: auto (float16 on CUDA, as OpenAI's loader "
                          "keeps CLIP there; bfloat16 on CPUs with fast bf16; float32 "
                          "elsewhere), float32, bfloat16, float16", PRECISION_CHOICES, run=True)
    threads: int = _opt(0, "CPU threads for torch; 0 = all physical cores", min=0, max=1024,
                        run=True)
    mlp_precision: str = _opt(
        "auto", "VCDN precision: auto (bfloat16 autocast where bf16 matrix products are fast: "
        "AMX or AVX512-BF16 CPUs, CUDA; float32 elsewhere), float32, bfloat16. Not exact but "
        "measured harmless: weight gradients agree with float32 to cosine >= 0.99, and whole runs "
        "differ from float32 no more than float32 does under another thread count "
        "(benchmarks/results/mlp-precision-agreement.json)", MLP_PRECISION_CHOICES, run=True)
    compile: str = _opt(
        "auto", "compiled kernels for CLIP's image tower and the VCDN (torch.compile; needs a C++ "
        "compiler on CPU, Triton on CUDA; compiled once per machine, cached on disk, kept "
        "across jobs in a process): auto (on for real-sized CLIP models), on, off (eager). "
        "Without a compiler, or if compiling fails, the run goes on eager and says so",
        COMPILE_CHOICES, run=True)
    render_ahead: bool = _opt(True, "ray-cast the next iteration's views in a background thread "
                              "while this one runs (exact: same views, same order)", run=True)
    render_threads: int = _opt(
        1, "with render_ahead: how many iterations ahead views are ray-cast, each cast in a "
        "thread of its own (exact: the views are drawn in iteration order). 1 suits a CPU run; "
        "beside a GPU, whose iteration is shorter than one 5-view cast, more threads keep the "
        "casts off the critical path (docs/speed.md)", min=1, max=64, run=True)
    view_pool: int = _opt(0, "approximation, off (0) by default: ray-cast this many jittered "
                          "views once per category and draw each iteration's views from them "
                          "instead of jittering afresh (a finite sample of the same distribution; "
                          "about 1.4 MB of memory per 224x224 view); must be 0 or >= n_views",
        min=0, max=10000)
    train_score: str = _opt("first_batch", "clip_score_train from: first_batch = the negated "
                            "semantic loss of augmentation batch 1 alone (the released "
                            "text_loss), all_batches = its mean over the batches",
                            TRAIN_SCORE_CHOICES)
    score_views: int = _opt(10, "evaluation views of clip_score_eval (chosen from the scene, "
                            "the category and the seed only)", min=1, max=1000)

    def __post_init__(self) -> None:
        for f in fields(self):
            choices = f.metadata.get("choices")
            value = getattr(self, f.name)
            if choices is not None and value not in choices:
                raise ValueError(f"{f.name} must be one of {', '.join(choices)}; got "
                                 f"{_short(value)}")
            # Each field's own range first: a sentence that names the setting and its bounds.
            check_bounds(f, value)
        positive_ints = ("iterations", "lr_step", "n_views", "n_augs", "fourier_features",
                         "mlp_width", "mlp_depth", "image_size", "max_views", "min_views",
                         "search_candidates", "search_batch", "search_image_size", "score_views")
        for name in positive_ints:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1; got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be positive; got {self.lr}")
        if not 0 <= self.ratio_min < self.ratio_max <= 1:
            raise ValueError(f"need 0 <= ratio_min < ratio_max <= 1; got {self.ratio_min}, "
                             f"{self.ratio_max}")
        for name in ("crop_scale", "second_crop_scale"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi <= 1:
                raise ValueError(f"{name} must satisfy 0 < lo <= hi <= 1; got {(lo, hi)}")
        if not 0 < self.fov < math.pi:
            raise ValueError(f"fov must be in (0, pi); got {self.fov}")
        if not 0 < self.camera_distance[0] <= self.camera_distance[1]:
            raise ValueError(f"camera_distance must be a positive range; got "
                             f"{self.camera_distance}")
        if self.min_views > self.max_views:
            raise ValueError(f"min_views ({self.min_views}) exceeds max_views ({self.max_views})")
        if self.view_pool < 0 or 0 < self.view_pool < self.n_views:
            raise ValueError(f"view_pool must be 0 (off) or at least n_views ({self.n_views}); "
                             f"got {self.view_pool}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0; got {self.threads}")
        check_text_template(self.text_template)

    # -- conversion -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict of every setting (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "StylizeSettings":
        """Build from a dict, coercing types; unknown keys and bad values raise ValueError."""
        if not isinstance(data, dict):
            raise ValueError(f"settings must be a mapping; got {type(data).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"unknown setting(s): {', '.join(unknown)}")
        hints = get_type_hints(cls)
        kwargs = {name: coerce_setting(name, hints[name], value) for name, value in data.items()}
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path: str | Path, overrides: dict[str, Any] | None = None
                  ) -> "StylizeSettings":
        """Read settings from a TOML file (top level or a `[stylize]` table)."""
        data = read_toml(path, "config file")
        data = data.get("stylize", data)
        data = {k: v for k, v in data.items() if not isinstance(v, dict)}
        data.update(overrides or {})
        return cls.from_dict(data)

    def replace(self, **changes: Any) -> "StylizeSettings":
        return dataclasses.replace(self, **changes)

    # -- the two kinds ----------------------------------------------------------------------------
    @property
    def method(self) -> "MethodSettings":
        """The method's settings of this run (what a row of the paper's tables varies)."""
        return MethodSettings(**{n: getattr(self, n) for n in METHOD_SETTINGS})

    @property
    def run(self) -> "RunSettings":
        """This run's run settings (how the machine executes it)."""
        return RunSettings(**{n: getattr(self, n) for n in RUN_SETTINGS})

    @classmethod
    def compose(cls, method: "MethodSettings", run: "RunSettings | None" = None
                ) -> "StylizeSettings":
        """The flat settings of ``method`` run with ``run`` (default: every run default)."""
        values = dataclasses.asdict(method)
        if run is not None:
            values.update(dataclasses.asdict(run))
        return cls(**values)


def _kind(name: str, run: bool, doc: str) -> type:
    """A frozen dataclass of the fields of ``StylizeSettings`` of one kind: the same names,
    types, defaults, help and bounds (each field is declared once, above); it validates as the
    flat record does."""
    hints = get_type_hints(StylizeSettings)
    own = [(f.name, hints[f.name], field(default=f.default, metadata=f.metadata))
           for f in fields(StylizeSettings) if f.metadata.get("run", False) is run]

    def __post_init__(self) -> None:
        StylizeSettings(**dataclasses.asdict(self))

    cls = dataclasses.make_dataclass(name, own, frozen=True, namespace={
        "__post_init__": __post_init__, "__doc__": doc,
        "to_dict": lambda self: {k: list(v) if isinstance(v, tuple) else v
                                 for k, v in dataclasses.asdict(self).items()}})
    cls.__module__ = __name__
    return cls


#: The names of the run settings, and of the method's settings (in field order).
RUN_SETTINGS = tuple(f.name for f in fields(StylizeSettings) if f.metadata.get("run"))
METHOD_SETTINGS = tuple(f.name for f in fields(StylizeSettings) if not f.metadata.get("run"))
MethodSettings = _kind("MethodSettings", False, "The method's settings: what a row of the "
                       "paper's tables varies; they decide what a run computes.")
RunSettings = _kind("RunSettings", True, "The run settings: how a machine executes a run "
                    "(device, threads, precision, render-ahead, batching).")


def coerce_setting(name: str, hint: Any, value: Any) -> Any:
    """Coerce `value` (possibly a string from a command line) to the type of setting `name`."""
    origin = get_origin(hint)
    try:
        if origin is tuple:
            args = get_args(hint)
            if isinstance(value, str):
                value = [v.strip() for v in value.split(",") if v.strip()]
            if not isinstance(value, (list, tuple)):
                raise ValueError
            item_type = args[0]
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(item_type(v) for v in value)
            if len(value) != len(args):
                raise ValueError
            return tuple(t(v) for t, v in zip(args, value))
        if hint is bool:
            if isinstance(value, str):
                low = value.lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError
            return bool(value)
        if hint is int:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(value)
        if hint is float:
            return float(value)
        if hint is str:
            if not isinstance(value, str):
                raise ValueError
            return value
    except (TypeError, ValueError):
        raise ValueError(f"setting {name} expects {getattr(hint, '__name__', hint)}; "
                         f"got {value!r}") from None
    return value
