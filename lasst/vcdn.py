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
                 depth: int = 4, progressive: bool = True, generator: torch.Generator | None = None,
                 displacement_head: bool = False) -> None:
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
        self._init_from(generator, list(self.trunk) + list(self.color_head)[:-1])
        self.displacement_head = None
        if displacement_head:
            # The released code's unused second head (benchmarks only: `lasst bench`'s reference
            # mode computes and discards it). Built without touching torch's global generator
            # and initialised after the colour network, so that network is the same either way.
            with torch.random.fork_rng(devices=[]):
                self.displacement_head = nn.Sequential(
                    nn.Linear(width, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(),
                    nn.Linear(width, 3))
            self._init_from(generator, list(self.displacement_head))

    @staticmethod
    def _init_from(generator: torch.Generator | None, modules: list[nn.Module]) -> None:
        # Re-initialise the hidden linears from the run's generator so a seed fixes the network.
        if generator is None:
            return
        for module in modules:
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
        return self.forward_encoded(self.encode(points))

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        """The constant part of the features, [v, cos 2πBv, sin 2πBv] (n, 3 + 2F), without the
        progressive band weights; compute it once per category and pass it to
        `forward_encoded` every iteration."""
        return fourier_features(points, self.B)

    def input_scale(self) -> torch.Tensor:
        """(3 + 2F,) per-feature factors of progressive encoding: 1 for v, the band weight for
        each cos and sin column."""
        ones = torch.ones(3, dtype=self.band_weights.dtype, device=self.band_weights.device)
        return torch.cat([ones, self.band_weights, self.band_weights])

    def forward_encoded(self, encoded: torch.Tensor, with_displacement: bool = False):
        """Residuals from `encode(points)`; the same function as `forward(points)`.

        The band weights are folded into the first layer's weight columns
        (W·(x∘s) = (W∘s)·x), so the (n, 3 + 2F) features are never rescaled per step.
        With `with_displacement` (a network built with `displacement_head=True`) it returns
        (residual, displacement), the second computed only to be discarded by the caller.
        """
        first = self.trunk[0]
        weight = first.weight * self.input_scale() if self.progressive else first.weight
        hidden = nn.functional.linear(encoded, weight, first.bias)
        hidden = self.trunk[1:](hidden)
        residual = torch.tanh(self.color_head(hidden)) / 2
        if with_displacement:
            if self.displacement_head is None:
                raise ValueError("this VCDN was built without a displacement head")
            return residual, self.displacement_head(hidden)
        return residual


def stylized_colors(initial: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    """clamp(C_ini + residual, 0, 1)."""
    return (initial + residual).clamp(0.0, 1.0)
