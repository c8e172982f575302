"""``SequenceVAE``: the variational sequence autoencoder of the eye and pose priors (paper
Sec. 4.1, Fig. "VSAE").

A 1D conv net over time. The encoder has N blocks of (conv k3 p1, 128 filters, LeakyReLU,
average pooling by 2), then a conv to the mean and log-variance of a 128-d latent **sequence**
at 1/2^N of the frame rate (eyes N=2: 6.25 Hz; pose N=4: 1.56 Hz). The decoder mirrors it with
nearest upsampling by 2 per block. Each latent vector stands for a short stretch of motion,
which is what makes the decoded motion smooth and plausible; the animation net predicts these
latent sequences rather than the raw parameters.

Lengths that are not a multiple of 2^N are padded at the end by repeating the last frame and
the output is cut back to the input length, so any T >= 1 works.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from training.configs import SequenceVAEConfig
from training.models.standardize import Standardize


class SequenceVAE(nn.Module):
    """One prior.

    Args:
        config: blocks (N), width, latent size and kernel.
        dim: the size of one frame's parameters (256 for z_eyes, 6 for the pose T).

    Sequences are (B, T, dim) at the interfaces, latents (B, T / 2^N, latent).
    """

    def __init__(self, config: SequenceVAEConfig, dim: int) -> None:
        super().__init__()
        self.config, self.dim = config, dim
        k, c, pad = config.kernel, config.channels, config.kernel // 2
        act = nn.LeakyReLU(0.2)
        enc: list[nn.Module] = []
        for i in range(config.blocks):
            enc += [nn.Conv1d(dim if i == 0 else c, c, k, padding=pad), act, nn.AvgPool1d(2)]
        self.encoder = nn.Sequential(*enc)
        self.to_latent = nn.Conv1d(c, 2 * config.latent, k, padding=pad)
        dec: list[nn.Module] = [nn.Conv1d(config.latent, c, k, padding=pad), act]
        for _ in range(config.blocks):
            dec += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv1d(c, c, k, padding=pad),
                    act]
        dec.append(nn.Conv1d(c, dim, k, padding=pad))
        self.decoder = nn.Sequential(*dec)
        self.stats = Standardize(dim)  # the training frames' statistics (set by the trainer)

    @property
    def factor(self) -> int:
        """Frames per latent step, 2^N."""
        return 2**self.config.blocks

    @property
    def decoder_context(self) -> int:
        """Latent steps each side that one decoded frame depends on: the decoder's convs reach
        ``kernel // 2`` steps at each of its N + 2 rates, ``2 (kernel // 2) 2^N`` frames in all,
        plus one step for where the frame sits inside its own step. The runtime's chunked
        inference decodes this much context around a chunk."""
        reach = 2 * (self.config.kernel // 2) * self.factor
        return math.ceil(reach / self.factor) + 1

    def latent_length(self, frames: int) -> int:
        """Latent steps for ``frames`` frames (the padded length / 2^N)."""
        return math.ceil(frames / self.factor)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar), each (B, ceil(T / 2^N), latent), of the sequence x (B, T, dim)."""
        t = x.shape[1]
        h = self.stats(x).transpose(1, 2)  # (B, dim, T)
        extra = self.latent_length(t) * self.factor - t
        if extra:
            h = F.pad(h, (0, extra), mode="replicate")
        mu, logvar = self.to_latent(self.encoder(h)).chunk(2, dim=1)  # (B, latent, T')
        return mu.transpose(1, 2), logvar.clamp(-20.0, 10.0).transpose(1, 2)

    def decode(self, z: torch.Tensor, frames: int | None = None) -> torch.Tensor:
        """(B, T, dim) from the latent sequence z (B, T', latent); T = ``frames`` (at most
        T' * 2^N), or the whole T' * 2^N."""
        x = self.decoder(z.transpose(1, 2)).transpose(1, 2)  # (B, T' * 2^N, dim)
        x = self.stats.inverse(x)
        return x if frames is None else x[:, :frames]

    def forward(
        self, x: torch.Tensor, *, sample: bool = True, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(x_hat, mu, logvar); the latent is sampled when ``sample``, else its mean."""
        mu, logvar = self.encode(x)
        z = mu
        if sample:
            z = mu + torch.randn(mu.shape, generator=generator) * torch.exp(0.5 * logvar)
        return self.decode(z, x.shape[1]), mu, logvar


def sequence_kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL to N(0, I), summed over latent dimensions, averaged over batch and latent steps."""
    return 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).sum(dim=-1).mean()
