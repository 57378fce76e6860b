"""CLIP guidance through Hugging Face `transformers`: loading, text/image encoding, augmentation.

A real run never uses random weights: `load_clip` either loads a saved model (a local directory,
the Hugging Face cache, or the hub) or raises `ModelUnavailableError` at once with a message that
says how to provide one.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
from pathlib import Path
from urllib.parse import urlparse

import kornia.augmentation as K
import numpy as np
import torch
import torch.nn.functional as F

from .env import DEFAULT_CLIP_MODEL  # noqa: F401  (the one default; re-exported)
# OpenAI CLIP's preprocessing statistics; a saved preprocessor_config.json overrides them.
OPENAI_CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


class ModelUnavailableError(RuntimeError):
    """The CLIP model could not be loaded (no local copy, no cache, no network)."""


def _how_to_provide(model: str) -> str:
    cache = os.environ.get("HF_HOME", str(Path.home() / ".cache" / "huggingface"))
    return (f"cannot load CLIP model '{model}': no local copy and the Hugging Face hub is not "
            f"reachable. Provide it one of three ways: pass a local directory "
            f"(--clip /path/to/model, saved with CLIPModel.save_pretrained and its tokenizer), "
            f"point HF_HOME at a cache that holds it (now {cache}), or download it once with "
            f"network access and then run with HF_HUB_OFFLINE=1")


def _hub_reachable(timeout: float = 3.0) -> bool:
    from huggingface_hub import constants

    url = urlparse(constants.ENDPOINT)
    port = url.port or (443 if url.scheme == "https" else 80)
    try:
        with socket.create_connection((url.hostname, port), timeout=timeout):
            return True
    except OSError:
        return False


def resolve_model_source(model: str) -> tuple[str, bool]:
    """Return (path_or_id, local_files_only) for `model`, or raise ModelUnavailableError fast.

    Order: an existing directory; the Hugging Face cache; the hub if it answers within seconds.
    """
    path = Path(model).expanduser()
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise ModelUnavailableError(f"cannot load CLIP model '{model}': the directory has no "
                                        f"config.json (save it with CLIPModel.save_pretrained)")
        return str(path), True
    if model.startswith((".", "/", "~")) or os.sep in model.strip("/").replace("/", "", 1):
        raise ModelUnavailableError(f"cannot load CLIP model '{model}': no such directory")
    from huggingface_hub import try_to_load_from_cache

    cached = try_to_load_from_cache(model, "config.json")
    if isinstance(cached, str) and os.path.isfile(cached):
        return model, True
    offline = os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on")
    if offline or not _hub_reachable():
        raise ModelUnavailableError(_how_to_provide(model))
    return model, False


def choose_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} requested but CUDA is not available")
    return device


def bf16_is_fast(device: torch.device) -> bool:
    """True where bfloat16 matrix products beat float32: CUDA GPUs of compute capability 8.0
    or later (Ampere on; `torch.cuda.is_bf16_supported()` is also true where bf16 is only
    emulated, e.g. a V100), CPUs with AMX/AVX512-BF16."""
    if device.type == "cuda":
        return torch.cuda.get_device_capability(device) >= (8, 0)
    if device.type == "cpu":
        return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())
    return False


ATTENTION_CHOICES = ("auto", "eager", "sdpa", "default")


def _set_attention(model, attention: str, device: torch.device) -> str:
    """Pick the attention kernel: the same mathematics, different speed. "auto" takes plain
    matrix products ("eager") on CPU, where for CLIP's 50-token sequences they run forward and
    backward faster than the fused kernel, and leaves the model's default elsewhere; "default"
    keeps whatever the model was loaded with. Returns the implementation in use."""
    if attention not in ATTENTION_CHOICES:
        raise ValueError(f"attention must be one of {', '.join(ATTENTION_CHOICES)}; "
                         f"got {attention!r}")
    if attention == "auto":
        attention = "eager" if device.type == "cpu" else "default"
    setter = getattr(model, "set_attn_implementation", None)
    if attention != "default" and setter is not None:
        setter(attention)
    return str(getattr(model.config, "_attn_implementation", None) or "default")


def auto_precision(device: torch.device) -> str:
    """CLIP's precision for `precision="auto"`: float16 on CUDA (what OpenAI's `clip.load`
    keeps there, so the released runs' numbers; tensor cores run it on every CUDA GPU, V100
    included), bfloat16 on CPUs whose bf16 matrix products are fast, float32 elsewhere."""
    if device.type == "cuda":
        return "float16"
    return "bfloat16" if bf16_is_fast(device) else "float32"


_HALF_TYPES = {"bfloat16": torch.bfloat16, "float16": torch.float16}


def _store_image_tower_in(model, dtype: torch.dtype) -> None:
    """Keep the image tower's matrix weights (linear layers, patch embedding, projection) in
    `dtype` (bfloat16 or float16). Autocast would round them to exactly these values on every
    call (it caches casts only for weights that require gradients); storing them once saves
    the copies. Layer norms and embeddings stay float32, as autocast computes them (OpenAI's
    float16 model computes its layer norms in float32 too)."""
    vm = model.vision_model
    modules = [m for m in vm.modules() if isinstance(m, torch.nn.Linear)]
    modules.append(model.visual_projection)
    conv = getattr(getattr(vm, "embeddings", None), "patch_embedding", None)
    if isinstance(conv, torch.nn.Conv2d):
        modules.append(conv)
    for module in modules:
        module.to(dtype)


def _is_plain_layer(layer) -> bool:
    """True for a pre-norm encoder layer of the shape `_class_token_of_layer` recomputes."""
    attn = getattr(layer, "self_attn", None)
    return (all(hasattr(layer, n) for n in ("layer_norm1", "layer_norm2", "mlp"))
            and attn is not None
            and all(hasattr(attn, n) for n in ("q_proj", "k_proj", "v_proj", "out_proj",
                                                "num_heads", "head_dim", "scale")))


def _class_token_of_layer(layer, hidden: torch.Tensor) -> torch.Tensor:
    """The class token's output (B, D) of a pre-norm encoder layer on hidden (B, T, D).

    Only the class token leaves the last layer (the pooled output), so its query, attention
    output, out-projection and MLP are computed for that one token, while keys and values still
    come from all T tokens: the same numbers as the full layer's row 0, about a tenth of the
    layer's work, forward and backward."""
    attn = layer.self_attn
    b, t, d = hidden.shape
    heads, head_dim = attn.num_heads, attn.head_dim
    x = layer.layer_norm1(hidden)
    q = attn.q_proj(x[:, :1]).view(b, 1, heads, head_dim).transpose(1, 2)
    k = attn.k_proj(x).view(b, t, heads, head_dim).transpose(1, 2)
    v = attn.v_proj(x).view(b, t, heads, head_dim).transpose(1, 2)
    weights = torch.softmax(torch.matmul(q, k.transpose(-1, -2)) * attn.scale, dim=-1,
                            dtype=torch.float32).to(q.dtype)
    mixed = torch.matmul(weights, v).transpose(1, 2).reshape(b, heads * head_dim)
    cls = hidden[:, 0] + attn.out_proj(mixed)
    return cls + layer.mlp(layer.layer_norm2(cls))


def vision_pooled(vm, x: torch.Tensor, cls_only_last_layer: bool = True) -> torch.Tensor:
    """The pooled output of the image tower `vm` (a CLIPVisionTransformer), with the patch
    embedding (a convolution whose stride is its kernel) computed as one matrix product over
    the flattened patches: the same function, and its backward to the input is a matrix
    product too instead of a slow convolution backward."""
    emb = getattr(vm, "embeddings", None)
    conv = getattr(emb, "patch_embedding", None)
    needed = ("pre_layrnorm", "encoder", "post_layernorm")
    if (not isinstance(conv, torch.nn.Conv2d) or conv.stride != conv.kernel_size
            or conv.padding != (0, 0) or not all(hasattr(vm, n) for n in needed)
            or x.shape[-1] % conv.kernel_size[0] or x.shape[-2] % conv.kernel_size[1]):
        return vm(pixel_values=x).pooler_output
    b, c, h, w = x.shape
    ph, pw = conv.kernel_size
    patches = (x.reshape(b, c, h // ph, ph, w // pw, pw).permute(0, 2, 4, 1, 3, 5)
               .reshape(b, (h // ph) * (w // pw), c * ph * pw))
    weight = conv.weight.reshape(conv.out_channels, -1)
    if not torch.is_autocast_enabled(x.device.type):
        patches = patches.to(weight.dtype)
    tokens = F.linear(patches, weight, conv.bias)
    hidden = torch.cat([emb.class_embedding.expand(b, 1, -1), tokens], dim=1)
    hidden = hidden + emb.position_embedding.weight
    hidden = vm.pre_layrnorm(hidden)
    layers = getattr(vm.encoder, "layers", None)
    if not cls_only_last_layer or layers is None or not _is_plain_layer(layers[-1]):
        last = vm.encoder(inputs_embeds=hidden).last_hidden_state
        return vm.post_layernorm(last[:, 0, :])
    for layer in layers[:-1]:
        out = layer(hidden, None)
        hidden = out[0] if isinstance(out, tuple) else out
    return vm.post_layernorm(_class_token_of_layer(layers[-1], hidden))


def projected_images(model, x: torch.Tensor, cls_only_last_layer: bool,
                     half: torch.dtype | None) -> torch.Tensor:
    """CLIP image embeddings (B, D) in float32 of normalised images x, under `half` autocast
    when given: the function `lasst.compiling` compiles (the model is an argument, so one
    compiled graph serves every copy of a model of this shape)."""
    autocast = (torch.autocast(x.device.type, dtype=half) if half is not None
                else contextlib.nullcontext())
    with autocast:
        emb = model.visual_projection(vision_pooled(model.vision_model, x, cls_only_last_layer))
    return emb.float()


def clip_image_flops(guide: ClipGuide, images: int) -> float:
    """FLOPs of the image tower for `images` images, forward plus backward to the input (no
    weight gradients: about twice the forward)."""
    cfg = guide.model.config.vision_config
    d, inter, layers = cfg.hidden_size, cfg.intermediate_size, cfg.num_hidden_layers
    patches = (cfg.image_size // cfg.patch_size) ** 2
    seq = patches + 1
    patch = 2 * patches * 3 * cfg.patch_size ** 2 * d
    per_layer = 2 * seq * d * d * 4 + 2 * seq * d * inter * 2 + 2 * seq * seq * d * 2
    proj = 2 * d * guide.model.config.projection_dim
    return 2.0 * images * (patch + layers * per_layer + proj)


class ClipGuide:
    """A frozen CLIP model with its tokenizer and image statistics.

    encode_text(list[str]) -> (k, D) and encode_images((B, 3, S, S) in [0,1]) -> (B, D);
    embeddings are not normalised (losses use cosine similarity).
    """

    def __init__(self, model, tokenizer, model_id: str, device: torch.device,
                 precision: str = "auto", mean=OPENAI_CLIP_MEAN, std=OPENAI_CLIP_STD,
                 attention: str = "auto", cls_only_last_layer: bool = True) -> None:
        # cls_only_last_layer=False runs the library's whole encoder (tests compare the two)
        self.cls_only_last_layer = cls_only_last_layer
        self.model = model.to(device).eval().requires_grad_(False)
        self.attention = _set_attention(self.model, attention, device)
        self.tokenizer = tokenizer
        self.model_id = model_id
        self.device = device
        if precision == "auto":
            precision = auto_precision(device)
        if precision not in ("float32", "bfloat16", "float16"):
            raise ValueError(f"precision must be auto, float32, bfloat16 or float16; got "
                             f"{precision!r}")
        self.precision = precision
        self.image_size = int(model.config.vision_config.image_size)
        self.mean = torch.tensor(mean, device=device).view(1, 3, 1, 1)
        self.std = torch.tensor(std, device=device).view(1, 3, 1, 1)
        if precision in _HALF_TYPES:
            _store_image_tower_in(self.model, _HALF_TYPES[precision])
        # set by lasst.compiling.prepare_kernels: the compiled tower for one input shape
        self.compiled_tower = None

    def autocast(self):
        if self.precision in _HALF_TYPES:
            return torch.autocast(self.device.type, dtype=_HALF_TYPES[self.precision])
        return contextlib.nullcontext()

    @torch.no_grad()
    def encode_text(self, texts: list[str]) -> torch.Tensor:
        if not texts or any(not t.strip() for t in texts):
            raise ValueError(f"texts must be non-empty strings; got {texts!r}")
        from .prompts import check_token_limit, guide_counter

        # Never cut a text (the words past the limit would be lost silently): the entry points
        # refuse such prompts before a run; this is the last guard.
        check_token_limit([(f"the text {t[:60]!r}", t) for t in texts], guide_counter(self))
        tok = self.tokenizer(texts, padding=True, return_tensors="pt").to(self.device)
        # precision="float16" runs the text tower in float16 too, as OpenAI's loader keeps the
        # whole model on CUDA; bfloat16 (no released counterpart) keeps it float32
        half = (torch.autocast(self.device.type, dtype=torch.float16)
                if self.precision == "float16" else contextlib.nullcontext())
        with half:
            out = self.model.text_model(input_ids=tok["input_ids"],
                                        attention_mask=tok.get("attention_mask"))
            return self.model.text_projection(out.pooler_output).float()

    def normalize(self, images: torch.Tensor) -> torch.Tensor:
        return (images - self.mean) / self.std

    def encode_images(self, images: torch.Tensor, normalized: bool = False) -> torch.Tensor:
        """images: (B, 3, S, S) RGB in [0, 1] (or already normalised); differentiable."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be (B, 3, H, W); got {tuple(images.shape)}")
        if images.shape[-2:] != (self.image_size, self.image_size):
            images = F.interpolate(images, size=(self.image_size, self.image_size),
                                   mode="bilinear", align_corners=False)
        x = images if normalized else self.normalize(images)
        half = _HALF_TYPES.get(self.precision)
        tower = self.compiled_tower
        if tower is not None and torch.is_grad_enabled() and tuple(x.shape) == tower.shape:
            return tower(self.model, x, self.cls_only_last_layer, half)
        return projected_images(self.model, x, self.cls_only_last_layer, half)

    @torch.no_grad()
    def encode_style_image(self, path: str | Path) -> torch.Tensor:
        """CLIP embedding (1, D) of a style image file: resized (short side) and centre-cropped."""
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as im:
                arr = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
        except FileNotFoundError:
            raise ValueError(f"style image not found: {path}") from None
        except (UnidentifiedImageError, OSError) as exc:
            raise ValueError(f"style image {path} cannot be read: {exc}") from None
        t = torch.from_numpy(arr).permute(2, 0, 1).unsqueeze(0).to(self.device)
        s = self.image_size
        h, w = t.shape[-2:]
        scale = s / min(h, w)
        t = F.interpolate(t, size=(max(s, round(h * scale)), max(s, round(w * scale))),
                          mode="bicubic", align_corners=False).clamp(0, 1)
        top, left = (t.shape[-2] - s) // 2, (t.shape[-1] - s) // 2
        return self.encode_images(t[..., top:top + s, left:left + s])


def load_clip(model: str = DEFAULT_CLIP_MODEL, device: str | torch.device = "auto",
              precision: str = "auto", attention: str = "auto") -> ClipGuide:
    """Load a CLIP model and tokenizer by hub id or local directory; fails fast, never random."""
    from transformers import AutoTokenizer, CLIPModel
    from transformers.utils import logging as hf_logging

    source, local_only = resolve_model_source(model)
    dev = device if isinstance(device, torch.device) else choose_device(device)
    verbosity = hf_logging.get_verbosity()
    hf_logging.set_verbosity_error()
    try:
        clip = CLIPModel.from_pretrained(source, local_files_only=local_only)
        tokenizer = AutoTokenizer.from_pretrained(source, local_files_only=local_only)
    except OSError as exc:
        raise ModelUnavailableError(f"{_how_to_provide(model)} ({exc})") from None
    finally:
        hf_logging.set_verbosity(verbosity)
    mean, std = OPENAI_CLIP_MEAN, OPENAI_CLIP_STD
    pre = Path(source) / "preprocessor_config.json"
    if local_only and pre.is_file():
        cfg = json.loads(pre.read_text())
        mean = tuple(cfg.get("image_mean", mean))
        std = tuple(cfg.get("image_std", std))
    return ClipGuide(clip, tokenizer, model, dev, precision, mean, std, attention)


def crop_box(images: torch.Tensor, box: torch.Tensor, size: int) -> torch.Tensor:
    """The pixels of `box` ((4, 2) corners x, y: top-left, top-right, bottom-right,
    bottom-left; whole pixels, the last row and column included) of every image, resized to
    `size` x `size` bilinearly with corners aligned: how kornia's RandomResizedCrop crops in
    its default slicing mode (coordinates truncated, the box clipped to the image)."""
    corners = box.detach().to("cpu", torch.long)
    h, w = images.shape[-2:]
    x0, y0 = max(int(corners[0, 0]), 0), max(int(corners[0, 1]), 0)
    x1, y1 = min(int(corners[1, 0]) + 1, w), min(int(corners[3, 1]) + 1, h)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"crop box {corners.tolist()} lies outside the {w}x{h} image")
    patch = images[..., y0:y1, x0:x1]
    if patch.shape[-2:] == (size, size):
        return patch
    return F.interpolate(patch, size=(size, size), mode="bilinear", align_corners=True)


class ClipAugment:
    """The two augmentation batches of an iteration, each sharing one draw across its views
    (as torchvision did on a batch): RandomResizedCrop(scale) -> RandomPerspective(p,
    distortion, fill 1) -> CLIP normalisation. Draws come from torch's global generator, seeded
    once per category by the pipeline.

    The random parameters are kornia's own draws (`forward_parameters`, public API, in the
    order the modules would make them); the crop slices the drawn box and resizes it
    (`crop_box`, what kornia's slicing crop does), and the perspective warp samples one shared
    grid (the draw is the same for the whole batch) with `grid_sample` instead of kornia's
    general per-image path: the same function to float rounding, a fraction of the overhead.
    `fused=False` runs the kornia modules themselves (the reference pattern).
    `set_crop_scale` changes the crop's scale range between iterations (the annealed second
    batch).
    """

    def __init__(self, guide: ClipGuide, crop_scale: tuple[float, float], perspective_p: float,
                 perspective_distortion: float, fused: bool = True) -> None:
        s = guide.image_size
        self.guide = guide
        self.size = s
        self.fused = fused
        self.crop_scale = tuple(float(c) for c in crop_scale)
        self.crop = K.RandomResizedCrop((s, s), scale=self.crop_scale, same_on_batch=True)
        self.perspective = K.RandomPerspective(distortion_scale=perspective_distortion,
                                               p=perspective_p, same_on_batch=True)
        self._base_grid: torch.Tensor | None = None

    def set_crop_scale(self, scale: tuple[float, float]) -> None:
        """Crop at `scale` (lo, hi) from the next call on."""
        scale = (float(scale[0]), float(scale[1]))
        if scale != self.crop_scale:
            self.crop_scale = scale
            self.crop = K.RandomResizedCrop((self.size, self.size), scale=scale,
                                            same_on_batch=True)

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, 3, H, W) in [0, 1] -> one augmented, normalised batch (B, 3, S, S)."""
        if not self.fused:
            x = self.crop(images)
            # kornia pads with zeros; shifting by one makes the padding the fill value 1.
            x = self.perspective(x - 1.0) + 1.0
            return self.guide.normalize(x)
        s = self.size
        params = self.crop.forward_parameters(images.shape)
        x = crop_box(images, params["src"][0], s)
        params = self.perspective.forward_parameters(x.shape)
        if bool(params["batch_prob"].any()):
            grid = self._perspective_grid(params["start_points"][:1], params["end_points"][:1])
            grid = grid.to(device=x.device, dtype=x.dtype).expand(x.shape[0], s, s, 2)
            x = F.grid_sample(x - 1.0, grid, mode="bilinear", padding_mode="zeros",
                              align_corners=True) + 1.0
        return self.guide.normalize(x)

    def _perspective_grid(self, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
        """(1, S, S, 2) sampling grid of the homography taking `start` corners to `end`
        (pixel coordinates, corners aligned), in grid_sample's normalised coordinates."""
        from kornia.geometry.transform import get_perspective_transform

        s = self.size
        m = get_perspective_transform(start.double().cpu(), end.double().cpu())[0]
        scale = 2.0 / (s - 1) if s > 1 else 1.0
        to_norm = torch.tensor([[scale, 0, -1], [0, scale, -1], [0, 0, 1]], dtype=torch.float64)
        dst_to_src = to_norm @ torch.linalg.inv(m) @ torch.linalg.inv(to_norm)
        if self._base_grid is None:
            lin = torch.linspace(-1, 1, s, dtype=torch.float64)
            gy, gx = torch.meshgrid(lin, lin, indexing="ij")
            self._base_grid = torch.stack([gx, gy, torch.ones_like(gx)], dim=-1)
        pts = self._base_grid @ dst_to_src.T
        return (pts[..., :2] / pts[..., 2:]).float().unsqueeze(0)
