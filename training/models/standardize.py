"""``Standardize``: per-dimension mean and std of the training frames, kept with a model.

The animation models work on standardized parameters (pose angles are ~0.05 rad, latents ~1,
so raw MSE terms would weigh them very differently) while their inputs and outputs stay raw;
the statistics are buffers, so they travel with the weights and into the ONNX graphs.
"""

from __future__ import annotations

import torch
from torch import nn


class Standardize(nn.Module):
    """``(x - mean) / std`` and back, over the last axis of size ``dim``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def set(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Store the statistics (std floored at 1e-6, so a constant dimension stays finite)."""
        self.mean.copy_(mean)
        self.std.copy_(std.clamp_min(1e-6))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Standardize."""
        return (x - self.mean) / self.std

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        """Back to raw values."""
        return x * self.std + self.mean
