"""A text-promptable 2D segmenter (CLIPSeg through `transformers`), loaded one way only.

:func:`load_segmenter` takes a hub id or a local directory saved with ``save_pretrained``, like
:func:`lasst.clip.load_clip`; it never runs on random weights: a directory that is not a CLIPSeg
model, or a checkpoint that leaves any weight uninitialised, is refused with one sentence.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from lasst.clip import ModelUnavailableError, choose_device, resolve_model_source

from lasst.env import DEFAULT_SEGMENTER_MODEL  # noqa: F401  (the one default; re-exported)


class TextSegmenter:
    """Per-pixel probabilities that a pixel shows each text prompt."""

    def __init__(self, model, tokenizer, name: str, device: torch.device, size: tuple[int, int],
                 mean: tuple[float, ...], std: tuple[float, ...]) -> None:
        self.model = model.to(device).eval()
        self.tokenizer = tokenizer
        self.name = name
        self.device = device
        self.size = size
        self.mean = torch.tensor(mean, dtype=torch.float32, device=device).view(1, 3, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32, device=device).view(1, 3, 1, 1)

    @torch.no_grad()
    def probabilities(self, images: torch.Tensor, prompts: list[str], batch: int = 16
                      ) -> torch.Tensor:
        """``images`` (B, H, W, 3) in [0, 1] -> (B, P, H, W) sigmoid probabilities (CPU)."""
        b, h, w, _ = images.shape
        text = self.tokenizer(list(prompts), padding=True, return_tensors="pt").to(self.device)
        out = torch.empty(b, len(prompts), h, w)
        for start in range(0, b, batch):
            chunk = images[start:start + batch].to(self.device).permute(0, 3, 1, 2).float()
            pix = F.interpolate(chunk, size=self.size, mode="bilinear", align_corners=False,
                                antialias=True)
            pix = (pix - self.mean) / self.std
            n = pix.shape[0]
            p = len(prompts)
            logits = self.model(input_ids=text["input_ids"].repeat(n, 1),
                                attention_mask=text["attention_mask"].repeat(n, 1),
                                pixel_values=pix.repeat_interleave(p, dim=0)).logits
            logits = logits.reshape(n, p, *logits.shape[-2:])
            prob = torch.sigmoid(F.interpolate(logits.float(), size=(h, w), mode="bilinear",
                                               align_corners=False))
            out[start:start + n] = prob.cpu()
        return out


def load_segmenter(model: str = DEFAULT_SEGMENTER_MODEL, device: str | torch.device = "auto"
                   ) -> TextSegmenter:
    """Load a CLIPSeg model and its processor by hub id or local directory; fails fast."""
    from transformers import AutoConfig, CLIPSegForImageSegmentation, CLIPSegProcessor
    from transformers.utils import logging as hf_logging

    try:
        source, local_only = resolve_model_source(model)
    except ModelUnavailableError as exc:
        raise ModelUnavailableError(
            str(exc).replace("CLIP model", "segmentation model").replace(
                "CLIPModel.save_pretrained", "CLIPSegForImageSegmentation.save_pretrained")
            .replace("--clip ", "--segmenter ")) from None
    dev = device if isinstance(device, torch.device) else choose_device(device)
    verbosity = hf_logging.get_verbosity()
    hf_logging.set_verbosity_error()
    try:
        config = AutoConfig.from_pretrained(source, local_files_only=local_only)
        if config.model_type != "clipseg":
            raise ModelUnavailableError(f"segmentation model '{model}' is a {config.model_type} "
                                        f"model, not CLIPSeg")
        net, info = CLIPSegForImageSegmentation.from_pretrained(
            source, local_files_only=local_only, output_loading_info=True)
        processor = CLIPSegProcessor.from_pretrained(source, local_files_only=local_only)
    except OSError as exc:
        raise ModelUnavailableError(f"cannot load segmentation model '{model}' ({exc})") from None
    finally:
        hf_logging.set_verbosity(verbosity)
    missing = sorted(info.get("missing_keys") or [])
    if missing:
        raise ModelUnavailableError(
            f"segmentation model '{model}' lacks {len(missing)} weights (first: {missing[0]}); "
            f"refusing to run it with random ones")
    ip = processor.image_processor
    size = getattr(ip, "size", None)
    if isinstance(size, (int, float)):
        hw = (int(size), int(size))
    else:  # a dict or transformers' SizeDict
        get = size.get if isinstance(size, dict) else (lambda k, d: getattr(size, k, d))
        hw = (int(get("height", None) or 352), int(get("width", None) or 352))
    mean = tuple(getattr(ip, "image_mean", None) or (0.485, 0.456, 0.406))
    std = tuple(getattr(ip, "image_std", None) or (0.229, 0.224, 0.225))
    return TextSegmenter(net, processor.tokenizer, model, dev, hw, mean, std)
