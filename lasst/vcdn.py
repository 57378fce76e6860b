"""Vertex Colour Deviation Network (VCDN): Fourier features + MLP predicting colour residuals."""

from __future__ import annotations

import math

import torch
from torch import nn


def fourier_features(points: torch.Tensor, B: torch.Tensor, band_weights: torch.Tensor | None = None
                     ) -> torch.Tensor:
    """[v, cos(2πBv)·w, sin(2πBv)·w] for points (n, 3) and B (F, 3); returns (n, 3 + 2F).

    band_weights: optional (F,) weights in [0, 1] (progressive encoding switches bands on).
    """
    if points.ndim != 2 or points.shape[1] != B.shape[1]:
        raise ValueError(f"points must be (n, {B.shape[1]}); got {tuple(points.shape)}")
    proj = 2 * math.pi * points @ B.T
    cos, sin = torch.cos(proj), torch.sin(proj)
    if band_weights is not None:
        cos = cos * band_weights
        sin = sin * band_weights
    return torch.cat([points, cos, sin], dim=1)


def progressive_band_weights(num_bands: int, step: int, total_steps: int,
                             device: torch.device | None = None) -> torch.Tensor:
    """Weights (F,) for progressive encoding at `step` of `total_steps`.

    Band i (ordered by increasing frequency) ramps linearly from 0 to 1; all bands are fully on
    by half of the run, as in Text2Mesh's progressive encoding.
    """
    tau = max(total_steps / 2, 1.0) / num_bands  # steps per band
    i = torch.arange(num_bands, device=device, dtype=torch.float32)
    return ((step - tau * i) / tau).clamp(0.0, 1.0)


class VCDN(nn.Module):
    """Maps unit-ball vertex positions (n, 3) to colour residuals (n, 3) in [-0.5, 0.5].

    B ~ N(0, sigma²) of shape (F, 3), sorted by frequency norm so progressive encoding opens the
    low frequencies first; trunk of `depth` hidden ReLU layers of `width`; colour head of two
    ReLU layers and a zero-initialised linear layer to 3 (so the network starts at residual 0);
    output tanh(x) / 2.
    """

    def __init__(self, num_frequencies: int = 256, sigma: float = 5.0, width: int = 256,
                 depth: int = 4, progressive: bool = True, generator: torch.Generator | None = None
                 ) -> None:
        super().__init__()
        B = torch.randn(num_frequencies, 3, generator=generator) * sigma
        B = B[torch.argsort(B.norm(dim=1))]
        self.register_buffer("B", B)
        self.progressive = progressive
        self.register_buffer("band_weights", torch.ones(num_frequencies))
        layers: list[nn.Module] = [nn.Linear(3 + 2 * num_frequencies, width), nn.ReLU()]
        for _ in range(depth):
            layers += [nn.Linear(width, width), nn.ReLU()]
        self.trunk = nn.Sequential(*layers)
        last = nn.Linear(width, 3)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.color_head = nn.Sequential(nn.Linear(width, width), nn.ReLU(),
                                        nn.Linear(width, width), nn.ReLU(), last)
        self._init_from(generator)

    def _init_from(self, generator: torch.Generator | None) -> None:
        # Re-initialise the hidden linears from the run's generator so a seed fixes the network.
        if generator is None:
            return
        for module in list(self.trunk) + list(self.color_head)[:-1]:
            if isinstance(module, nn.Linear):
                bound = 1.0 / math.sqrt(module.in_features)
                with torch.no_grad():
                    module.weight.uniform_(-bound, bound, generator=generator)
                    module.bias.uniform_(-bound, bound, generator=generator)

    def set_step(self, step: int, total_steps: int) -> None:
        """Update progressive-encoding weights for optimisation step `step`."""
        if self.progressive:
            self.band_weights.copy_(progressive_band_weights(
                self.B.shape[0], step, total_steps, self.B.device))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        features = fourier_features(points, self.B, self.band_weights)
        return torch.tanh(self.color_head(self.trunk(features))) / 2


def stylized_colors(initial: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    """clamp(C_ini + residual, 0, 1)."""
    return (initial + residual).clamp(0.0, 1.0)
