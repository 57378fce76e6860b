"""Vertex Colour Deviation Network (VCDN): Fourier features + MLP predicting colour residuals."""

from __future__ import annotations

import math

import torch
from torch import nn

from .clip import bf16_is_fast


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


PROGRESSIVE_SCHEDULES = ("released", "half_run")


def progressive_band_weights(num_bands: int, step: int, total_steps: int,
                             device: torch.device | None = None,
                             schedule: str = "released") -> torch.Tensor:
    """Weights (F,) for progressive encoding at `step` of `total_steps`: band i gets
    clamp((step - tau i) / tau, 0, 1).

    schedule "released": tau = 2 F / T, the released code's (every band open by step
    ~187 of 700 for F = 256); "half_run": tau = (T / 2) / F, every band open at half the run.
    """
    if schedule == "released":
        tau = 2.0 * num_bands / max(total_steps, 1)
    elif schedule == "half_run":
        tau = max(total_steps / 2, 1.0) / num_bands
    else:
        raise ValueError(f"schedule must be one of {', '.join(PROGRESSIVE_SCHEDULES)}; "
                         f"got {schedule!r}")
    i = torch.arange(num_bands, device=device, dtype=torch.float32)
    return ((step - tau * i) / tau).clamp(0.0, 1.0)


class VCDN(nn.Module):
    """Maps unit-ball vertex positions (n, 3) to colour residuals (n, 3) in [-0.5, 0.5].

    B ~ N(0, sigma²) of shape (F, 3); with band_order "frequency" its rows are sorted by norm so
    progressive encoding opens the low frequencies first, with "random" (the released code's
    effective order: its sort acted on the 3 coordinate rows, not on the frequencies) they
    open in the order drawn; trunk of `depth` hidden ReLU layers of `width`; colour head of two
    ReLU layers and a zero-initialised linear layer to 3 (so the network starts at residual 0);
    output tanh(x) / 2.
    """

    def __init__(self, num_frequencies: int = 256, sigma: float = 5.0, width: int = 256,
                 depth: int = 4, progressive: bool = True, generator: torch.Generator | None = None,
                 schedule: str = "released",
                 band_order: str = "random") -> None:
        super().__init__()
        if band_order not in ("random", "frequency"):
            raise ValueError(f"band_order must be random or frequency; got {band_order!r}")
        B = torch.randn(num_frequencies, 3, generator=generator) * sigma
        if band_order == "frequency":
            B = B[torch.argsort(B.norm(dim=1))]
        self.register_buffer("B", B)
        self.progressive = progressive
        self.schedule = schedule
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
                self.B.shape[0], step, total_steps, self.B.device, self.schedule))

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

    def hidden(self, encoded: torch.Tensor) -> torch.Tensor:
        """The trunk's output (n, width) from `encode(points)`.

        The band weights are folded into the first layer's weight columns
        (W·(x∘s) = (W∘s)·x), so the (n, 3 + 2F) features are never rescaled per step.
        """
        first = self.trunk[0]
        weight = first.weight * self.input_scale() if self.progressive else first.weight
        return self.trunk[1:](nn.functional.linear(encoded, weight, first.bias))

    def forward_encoded(self, encoded: torch.Tensor) -> torch.Tensor:
        """Residuals from `encode(points)`; the same function as `forward(points)`."""
        return torch.tanh(self.color_head(self.hidden(encoded))) / 2


def stylized_colors(initial: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    """clamp(C_ini + residual, 0, 1)."""
    return (initial + residual).clamp(0.0, 1.0)


def mlp_uses_bf16(settings, device: torch.device) -> bool:
    """Whether the VCDN runs under bf16 autocast (`settings.mlp_precision`, a StylizeSettings
    field; "auto" where bf16 matrix products are fast)."""
    if settings.mlp_precision == "float32":
        return False
    return settings.mlp_precision == "bfloat16" or bf16_is_fast(device)
