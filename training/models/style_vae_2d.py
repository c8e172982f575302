"""``StyleVAE2D``: the small fully connected VAE that maps z_style (128-d) to a 2D style space
and back (paper Sec. 4.2), so the style space can be drawn as a grid (the style map) and a
person can pick a style by pointing at it."""

from __future__ import annotations

import torch
from torch import nn

from training.configs import StyleVAE2DConfig


class StyleVAE2D(nn.Module):
    """z_style (B, 128) <-> a 2D point (B, 2); two hidden layers of 1024 each way."""

    def __init__(self, config: StyleVAE2DConfig) -> None:
        super().__init__()
        self.config = config
        h, act = config.hidden, nn.LeakyReLU(0.2)
        self.encoder = nn.Sequential(nn.Linear(config.style, h), act, nn.Linear(h, h), act,
                                     nn.Linear(h, 2 * config.latent))
        self.decoder = nn.Sequential(nn.Linear(config.latent, h), act, nn.Linear(h, h), act,
                                     nn.Linear(h, config.style))

    def encode(self, z_style: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar) of the 2D point, each (B, 2)."""
        mu, logvar = self.encoder(z_style).chunk(2, dim=1)
        return mu, logvar.clamp(-20.0, 10.0)

    def decode(self, point: torch.Tensor) -> torch.Tensor:
        """z_style (B, 128) of 2D points (B, 2)."""
        return self.decoder(point)

    def forward(
        self, z_style: torch.Tensor, *, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(z_style_hat, mu, logvar), decoding a sampled point."""
        mu, logvar = self.encode(z_style)
        point = mu + torch.randn(mu.shape, generator=generator) * torch.exp(0.5 * logvar)
        return self.decode(point), mu, logvar
