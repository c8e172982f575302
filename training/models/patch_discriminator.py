"""``PatchDiscriminator``: the pix2pix-style patch discriminator (Isola et al. 2017) that the
face VAE (paper Sec. 3) and the neural renderer (Sec. 3.1) train against.

Each output logit judges one receptive-field patch of the input as real or generated, so the
loss pushes local texture statistics (sharp lip edges, teeth, lashes) rather than the global
layout, which the L1 term already matches. We use the least-squares objective (LSGAN), which
is stable without spectral tricks at these sizes.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class PatchDiscriminator(nn.Module):
    """Stride-2 4x4 convs with LeakyReLU, then a 3x3 conv to one logit per patch.

    Args:
        in_channels: image channels (3 for RGB).
        channels: the conv widths; each halves the resolution.
    """

    def __init__(self, in_channels: int = 3, channels: Sequence[int] = (64, 128, 256)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for i, (cin, cout) in enumerate(zip((in_channels, *channels[:-1]), channels, strict=True)):
            layers.append(nn.Conv2d(cin, cout, 4, stride=2, padding=1))
            if i > 0:
                layers.append(nn.GroupNorm(min(8, cout), cout))
            layers.append(nn.LeakyReLU(0.2))
        layers.append(nn.Conv2d(channels[-1], 1, 3, padding=1))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, 1, H / 2^n, W / 2^n) patch logits."""
        return self.net(x)


def lsgan_d_loss(real: torch.Tensor, fake: torch.Tensor) -> torch.Tensor:
    """Discriminator loss: real patches towards 1, generated towards 0."""
    return 0.5 * ((real - 1.0).square().mean() + fake.square().mean())


def lsgan_g_loss(fake: torch.Tensor) -> torch.Tensor:
    """Generator loss: generated patches towards 1."""
    return (fake - 1.0).square().mean()
