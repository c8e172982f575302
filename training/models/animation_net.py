"""``AnimationNet``: viseme IDs + z_style -> X_mouth, Z_eyes, Z_pose (paper Sec. 4.2).

The input is one viseme ID per 25 fps frame (a viseme's duration is its number of repeats).
Each ID is embedded, joined with z_style (the same vector at every frame), and run through 1D
convs (128 filters, kernel 9, padding 4). Three heads read the features: X_mouth (256 per frame,
the mouth VAE's latent) at the frame rate, and the latent sequences of the eye prior (Z_eyes, one
step per 4 frames) and the pose prior (Z_pose, one per 16), after average pooling to their rates;
the priors' decoders turn those into eye and pose parameters.

Lengths that are not a multiple of the coarsest rate are padded at the end by repeating the
last frame's features, and each output is cut to ``ceil(T / factor)`` steps, the length the
priors' encoders give for T frames.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from training.configs import AnimationNetConfig
from training.models.standardize import Standardize


class AnimationNet(nn.Module):
    """(visemes (B, T) int64, z_style (B, style)) -> (x_mouth (B, T, mouth),
    z_eyes (B, ceil(T/4), eyes_latent), z_pose (B, ceil(T/16), pose_latent))."""

    def __init__(self, config: AnimationNetConfig) -> None:
        super().__init__()
        self.config = config
        c, k = config.channels, config.kernel
        self.embed = nn.Embedding(config.n_visemes, c)
        self.style = nn.Linear(config.style, c)
        layers: list[nn.Module] = []
        for i in range(config.layers):
            layers += [nn.Conv1d(2 * c if i == 0 else c, c, k, padding=k // 2), nn.LeakyReLU(0.2)]
            if config.dropout > 0:  # only then: the layer indices of dropout-free runs stay put
                layers.append(nn.Dropout(config.dropout))
        self.convs = nn.Sequential(*layers)
        self.mouth = nn.Conv1d(c, config.mouth, 1)
        kh = 2 * self.head_reach + 1
        self.eyes = nn.Sequential(nn.AvgPool1d(config.eyes_factor),
                                  nn.Conv1d(c, config.eyes_latent, kh, padding=self.head_reach))
        self.pose = nn.Sequential(nn.AvgPool1d(config.pose_factor),
                                  nn.Conv1d(c, config.pose_latent, kh, padding=self.head_reach))
        self.mouth_stats = Standardize(config.mouth)  # X_mouth: predicted standardized

    head_reach = 1
    """Pooled steps each side that the Z_eyes / Z_pose heads' convolution (kernel 3) reads."""

    @property
    def receptive_field(self) -> int:
        """Frames of input that one feature frame (and so one X_mouth frame) depends on, each
        side: ``layers * (kernel // 2)`` (24 for the cpu preset). A Z_eyes step also reads the
        feature frames of its neighbours (``head_reach``): 24 + 4 + 4 frames each side of its
        block; a Z_pose step 24 + 16 + 16."""
        return self.config.layers * (self.config.kernel // 2)

    def forward(
        self, visemes: torch.Tensor, z_style: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        t = visemes.shape[1]
        c = self.config
        extra = math.ceil(t / c.pose_factor) * c.pose_factor - t
        if extra:
            # Repeating the last viseme is the same as repeating its features: the style part
            # is constant over time.
            visemes = F.pad(visemes[:, None].float(), (0, extra), mode="replicate")[:, 0].long()
        x_mouth, z_eyes, z_pose = self.forward_aligned(visemes, z_style)
        return (x_mouth[:, :t], z_eyes[:, : math.ceil(t / c.eyes_factor)],
                z_pose[:, : math.ceil(t / c.pose_factor)])

    def forward_aligned(
        self, visemes: torch.Tensor, z_style: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``forward`` for T a multiple of ``pose_factor`` (no padding): the exported graph,
        whose caller pads the visemes by repeating the last one."""
        h = self.embed(visemes).transpose(1, 2)  # (B, C, T)
        s = self.style(z_style)[:, :, None].expand_as(h)  # (B, C, T)
        h = self.convs(torch.cat([h, s], dim=1))  # (B, C, T)
        x_mouth = self.mouth_stats.inverse(self.mouth(h).transpose(1, 2))
        return x_mouth, self.eyes(h).transpose(1, 2), self.pose(h).transpose(1, 2)
