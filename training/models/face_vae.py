"""``FaceVAE``: one region's variational autoencoder over blendshape weights b and its dynamic
texture (paper Sec. 3), and the rule that decides which region owns which of the six weights.

The encoder reads the region's texture crop (at the config's working scale) and b; z has 256
dimensions. The decoder turns z back into the texture and into the weights the region *owns*.
The texture is decoded as an offset from the training frames' mean texture: the offset goes
through the working size, the mean is kept at full size, so the static high-frequency detail
(which a half-size model cannot draw) is never lost.

**Who owns b.** The paper trains two VAEs that each "reconstruct shape weights b", but the
runtime must get each weight from one place. We give every PCA blendshape to the region whose
atlas rectangle holds most of its vertex displacement energy (``b_owners``). On our head that is
component 4 (brow raise / lower, the coarse part of the blinks) for the eyes, and the other five
(jaw, lips, smile/frown, cheeks) for the mouth, so brow geometry moves with the eye texture that
draws the brows. Each decoder's ``b`` output is zero on the components it does not own (a fixed
mask inside the graph), so the runtime's blend is ``b = b_mouth + b_eyes`` with no overlap.
Both encoders still read all six weights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from avatar_runtime.render.head import HeadModel
from training.configs import FaceVAEConfig

REGIONS = ("mouth", "eyes")
N_B = 6


def b_owners(head: HeadModel) -> dict[str, tuple[bool, ...]]:
    """Region -> a 6-long mask of the blendshape weights it owns.

    A component belongs to the region whose UV rectangle holds the larger share of its squared
    vertex displacement (vertices whose UV falls inside the rectangle); ties, including a
    component that moves neither region, go to the mouth.
    """
    energy = {}
    for region, rect in (("mouth", head.mouth_rect), ("eyes", head.eyes_rect)):
        u0, v0, u1, v1 = rect.as_tuple()
        uv = head.uvs
        inside = (uv[:, 0] >= u0) & (uv[:, 0] <= u1) & (uv[:, 1] >= v0) & (uv[:, 1] <= v1)
        d = np.square(head.blendshapes).sum(axis=2)  # (6, V)
        energy[region] = d[:, inside].sum(axis=1)
    eyes = energy["eyes"] > energy["mouth"]
    return {"mouth": tuple(bool(not e) for e in eyes), "eyes": tuple(bool(e) for e in eyes)}


def working_shape(full: tuple[int, int], scale: float, levels: int) -> tuple[int, int]:
    """(h, w) the VAE works at: ``full * scale`` rounded up to a multiple of ``2**levels``."""
    m = 2**levels
    return tuple(max(m, math.ceil(s * scale / m) * m) for s in full)  # type: ignore[return-value]


class FaceVAE(nn.Module):
    """The VAE of one face region.

    Args:
        config: the architecture.
        tex_shape: (h, w) of the region's atlas rectangle, the size the runtime uploads.
        b_owned: 6 booleans, the weights this region's decoder reconstructs (``b_owners``).

    Textures are (B, 3, h, w) float in [0, 1] at ``self.shape`` (the working size) unless a
    name says ``full``.
    """

    def __init__(
        self, config: FaceVAEConfig, tex_shape: tuple[int, int], b_owned: Sequence[bool]
    ) -> None:
        super().__init__()
        if len(b_owned) != N_B:
            raise ValueError(f"b_owned needs {N_B} flags, got {len(b_owned)}")
        self.config = config
        self.tex_shape = (int(tex_shape[0]), int(tex_shape[1]))
        self.shape = working_shape(self.tex_shape, config.tex_scale, len(config.channels))
        self.register_buffer("b_mask", torch.tensor(b_owned, dtype=torch.float32))
        # The training frames' mean texture, at full size and at the working size (set_mean).
        self.register_buffer("tex_mean", torch.zeros(3, *self.tex_shape))
        self.register_buffer("tex_mean_small", torch.zeros(3, *self.shape))
        c = config.channels
        h0, w0 = (s // 2 ** len(c) for s in self.shape)
        self.grid = (h0, w0)
        act = nn.LeakyReLU(0.2)

        enc: list[nn.Module] = []
        for cin, cout in zip((3, *c[:-1]), c, strict=True):
            enc += [nn.Conv2d(cin, cout, 4, stride=2, padding=1), act]
        enc += [nn.Conv2d(c[-1], config.bottleneck, 1), act, nn.Flatten()]
        self.enc_tex = nn.Sequential(*enc)
        self.enc_b = nn.Sequential(nn.Linear(N_B, config.b_hidden), act)
        feat = config.bottleneck * h0 * w0
        self.enc_fc = nn.Sequential(
            nn.Linear(feat + config.b_hidden, config.hidden), act,
            nn.Linear(config.hidden, 2 * config.latent),
        )

        self.dec_fc = nn.Sequential(nn.Linear(config.latent, feat), act)
        dec: list[nn.Module] = []
        rc = tuple(reversed(c))
        for cin, cout in zip((config.bottleneck, *rc[:-1]), rc, strict=True):
            dec += [nn.ConvTranspose2d(cin, cout, 4, stride=2, padding=1), act]
        out = nn.Conv2d(c[0], 3, 3, padding=1)
        nn.init.zeros_(out.weight)  # start at the mean texture: offset 0 for every z
        nn.init.zeros_(out.bias)
        self.dec_tex = nn.Sequential(*dec, out)
        self.dec_b = nn.Sequential(
            nn.Linear(config.latent, config.b_hidden), act, nn.Linear(config.b_hidden, N_B)
        )

    @torch.no_grad()
    def set_mean(self, tex_mean: torch.Tensor) -> None:
        """Store the training frames' mean texture (3, H, W) in [0, 1] at full size."""
        self.tex_mean.copy_(tex_mean)
        self.tex_mean_small.copy_(resize_to(tex_mean[None].float(), self.shape)[0])

    def encode(self, tex: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar) of q(z | tex, b), each (B, latent)."""
        h = torch.cat([self.enc_tex(tex - self.tex_mean_small), self.enc_b(b)], dim=1)
        mu, logvar = self.enc_fc(h).float().chunk(2, dim=1)
        return mu, logvar.clamp(-20.0, 10.0)

    def decode_delta(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(b, delta): the owned weights (others exactly 0), (B, 6), and the texture's offset
        from the mean at the working size, (B, 3, h, w) in [-1, 1]."""
        h = self.dec_fc(z).view(-1, self.config.bottleneck, *self.grid)  # (B, C, h0, w0)
        delta = torch.tanh(self.dec_tex(h))  # (B, 3, h, w)
        b = self.dec_b(z) * self.b_mask  # (B, 6)
        return b, delta

    def decode(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(b, tex): the owned weights and the texture at the working size (B, 3, h, w)."""
        b, delta = self.decode_delta(z)
        return b, self.tex_mean_small + delta

    def decode_full(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What the runtime gets: (b (B, 6), tex (B, H, W, 3) in [0, 1] at the atlas rectangle
        size, channels last so it uploads as is).

        The full-size mean carries the static detail (skin grain, lashes) at full resolution;
        only the offset from it goes through the working size and is resized up."""
        b, delta = self.decode_delta(z)
        return b, full_from_delta(self.tex_mean, delta).permute(0, 2, 3, 1)

    def forward(
        self,
        tex: torch.Tensor,
        b: torch.Tensor,
        *,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reconstruct: (b_hat, tex_hat, mu, logvar); z is sampled when ``sample`` (noise from
        ``generator``, so a resumed run draws what an uninterrupted one would), else z = mu."""
        mu, logvar = self.encode(tex, b)
        if sample:
            eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
            z = mu + eps * torch.exp(0.5 * logvar)
        else:
            z = mu
        b_hat, tex_hat = self.decode(z)
        return b_hat, tex_hat, mu, logvar

    def decoder_flops(self) -> int:
        """Multiply-adds x 2 of one ``decode_full`` call (batch 1), counted from the layers."""
        macs = 0
        h, w = self.grid
        macs += self.dec_fc[0].in_features * self.dec_fc[0].out_features
        for m in self.dec_tex:
            if isinstance(m, nn.ConvTranspose2d):
                h, w = h * 2, w * 2
                macs += h * w * m.in_channels * m.out_channels * 4  # 4 of 16 taps per output
            elif isinstance(m, nn.Conv2d):
                macs += h * w * m.in_channels * m.out_channels * 9
        macs += sum(m.in_features * m.out_features for m in self.dec_b if isinstance(m, nn.Linear))
        return 2 * macs


def full_from_delta(tex_mean: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) in [0, 1]: the full-size mean plus a working-size offset resized up
    (bilinear), the one way every method here goes from the working size to the rectangle."""
    up = F.interpolate(delta, size=tex_mean.shape[-2:], mode="bilinear", align_corners=False)
    return (tex_mean + up).clamp(0.0, 1.0)


def to_unit(tex: torch.Tensor) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, H, W) in [0, 1]."""
    return tex.permute(0, 3, 1, 2).float().div_(255.0)


def resize_to(tex: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """Area-correct downscale (bilinear with antialias) of (B, 3, H, W) to ``shape``."""
    if tuple(tex.shape[-2:]) == tuple(shape):
        return tex
    return F.interpolate(tex, size=shape, mode="bilinear", align_corners=False, antialias=True)


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)) summed over z, averaged over the batch."""
    return 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).sum(dim=1).mean()
