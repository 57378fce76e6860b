"""Losses: CLIP semantic and forbidden terms, HSV and RGB colour regularisers."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from kornia.color import rgb_to_hsv as _kornia_rgb_to_hsv


def rgb_to_hsv(rgb: torch.Tensor) -> torch.Tensor:
    """(n, 3) RGB in [0, 1] -> (n, 3) HSV with hue in [0, 1), saturation and value in [0, 1]."""
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f"rgb must be (n, 3); got {tuple(rgb.shape)}")
    hsv = _kornia_rgb_to_hsv(rgb.T.unsqueeze(-1), eps=1e-8).squeeze(-1).T
    hue = hsv[:, 0] / (2 * math.pi)
    return torch.stack([hue - torch.floor(hue), hsv[:, 1], hsv[:, 2]], dim=1)


def hsv_loss(stylized: torch.Tensor, initial: torch.Tensor,
             weights: tuple[float, float, float], shifted: bool = True) -> torch.Tensor:
    """w_h·mean circular hue distance min(|h1-h2|, 1-|h1-h2|) + w_s·mean|s1-s2| + w_v·mean|v1-v2|.

    stylized, initial: (n, 3) RGB in [0, 1]. shifted: convert 0.5·c + 0.5 instead of c, as the
    released script did (its converter expected colours in [-1, 1]); the hue is unchanged,
    saturation and value differences shrink.
    """
    if stylized.shape != initial.shape:
        raise ValueError(f"shapes differ: {tuple(stylized.shape)} vs {tuple(initial.shape)}")
    if shifted:
        stylized, initial = 0.5 * stylized + 0.5, 0.5 * initial + 0.5
    a, b = rgb_to_hsv(stylized), rgb_to_hsv(initial)
    dh = (a[:, 0] - b[:, 0]).abs()
    dh = torch.minimum(dh, 1 - dh)
    return (weights[0] * dh.mean() + weights[1] * (a[:, 1] - b[:, 1]).abs().mean()
            + weights[2] * (a[:, 2] - b[:, 2]).abs().mean())


def rgb_loss(stylized: torch.Tensor, initial: torch.Tensor, weight: float) -> torch.Tensor:
    """weight · mean L1 distance in RGB."""
    if stylized.shape != initial.shape:
        raise ValueError(f"shapes differ: {tuple(stylized.shape)} vs {tuple(initial.shape)}")
    return weight * (stylized - initial).abs().mean()


def semantic_loss(image_embeddings: torch.Tensor, target_embedding: torch.Tensor) -> torch.Tensor:
    """-cos(mean of the image embeddings (k, D), target (D,))."""
    mean = image_embeddings.mean(dim=0)
    return -F.cosine_similarity(mean, target_embedding, dim=0)


def forbidden_loss(image_embeddings: torch.Tensor, forbidden_embeddings: torch.Tensor,
                   weight: float) -> torch.Tensor:
    """weight · (cos(mean image embedding, mean forbidden embedding) - 1)."""
    mean = image_embeddings.mean(dim=0)
    return weight * (F.cosine_similarity(mean, forbidden_embeddings.mean(dim=0), dim=0) - 1)
