"""``StyleEncoder``: the variational style encoder (paper Sec. 4.2).

It reads a sequence of the 518-d animation parameters (z_mouth, z_eyes, pose), runs 1D convs
(128 filters, kernel 9, padding 4) and pools over time into the mean and log-variance of one
128-d z_style for the whole sequence: what stays constant over a few seconds of a performance
(its speaking style and emotion) rather than what is said, which the animation net gets from
the visemes.
"""

from __future__ import annotations

import torch
from torch import nn

from training.configs import StyleEncoderConfig
from training.models.standardize import Standardize


class StyleEncoder(nn.Module):
    """X (B, T, dim) -> (mu, logvar), each (B, style).

    Args:
        config: the architecture.
        dim: the size of one frame of X (518).
    """

    def __init__(self, config: StyleEncoderConfig, dim: int = 518) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        for i in range(config.layers):
            layers += [nn.Conv1d(dim if i == 0 else config.channels, config.channels,
                                 config.kernel, padding=config.kernel // 2), nn.LeakyReLU(0.2)]
        self.convs = nn.Sequential(*layers)
        self.head = nn.Linear(config.channels, 2 * config.style)
        self.stats = Standardize(dim)  # the input is standardized

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.convs(self.stats(x).transpose(1, 2)).mean(dim=2)  # (B, C): pooled over time
        mu, logvar = self.head(h).chunk(2, dim=1)
        return mu, logvar.clamp(-20.0, 10.0)
