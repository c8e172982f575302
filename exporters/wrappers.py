"""Export-only modules: the part of a trained model that goes into the bundle, with the I/O the
runtime's contract names (STYLE.md section 1: ``exporters/wrappers.py``)."""

from __future__ import annotations

import torch
from torch import nn

from training.models.animation_net import AnimationNet
from training.models.face_vae import FaceVAE
from training.models.renderer_unet import NeuralRenderer, composite, rgba
from training.models.sequence_vae import SequenceVAE
from training.models.style_vae_2d import StyleVAE2D


class FaceDecoderExport(nn.Module):
    """z -> (b, tex): a region's decoder as the runtime calls it.

    ``b`` (B, 6) is zero outside the weights the region owns, so the runtime adds the two
    regions' outputs; ``tex`` (B, H, W, 3) float in [0, 1] is at the atlas rectangle's size,
    channels last, ready to upload (the resize from the working size is in the graph).
    """

    def __init__(self, vae: FaceVAE) -> None:
        super().__init__()
        self.vae = vae

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.vae.decode_full(z)


class AnimationNetExport(nn.Module):
    """(visemes (B, T) int64, z_style (B, 128)) -> (x_mouth, Z_eyes, Z_pose), for T a multiple
    of 16: the runtime pads the visemes by repeating the last one, which gives the same result
    as the torch model's own padding (``AnimationNet.forward``)."""

    def __init__(self, net: AnimationNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, visemes: torch.Tensor, z_style: torch.Tensor):
        return self.net.forward_aligned(visemes, z_style)


class PriorDecoderExport(nn.Module):
    """A prior's decoder: Z (B, T', 128) -> x (B, T' * 2^N, dim), raw (de-standardized)."""

    def __init__(self, prior: SequenceVAE) -> None:
        super().__init__()
        self.prior = prior

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.prior.decode(z)


class StyleDecoder2DExport(nn.Module):
    """A 2D style-map point (B, 2) -> z_style (B, 128)."""

    def __init__(self, vae: StyleVAE2D) -> None:
        super().__init__()
        self.vae = vae

    def forward(self, point: torch.Tensor) -> torch.Tensor:
        return self.vae.decode(point)


class StyleEncoderExport(nn.Module):
    """A parameter sequence x (B, T, 518) -> z_style (B, 128), the mean of q(z_style | X):
    what the presets are made of (``training.animation_infer.style_of``)."""

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x)[0]


class RendererExport(nn.Module):
    """The neural renderer as the runtime calls it: the raster's ``i_orig`` (B, 4, H, W) float
    in [0, 1] (RGB + the binary mask as alpha) -> ``rgba`` (B, 4, H, W) in [0, 1], colour =
    (alpha I_orig + beta I_corr) / max(F, eps) and A = F, ready for any background. With
    ``with_plate`` it also takes ``i_backg`` (B, 3, H, W) and gives ``i_out``, the paper's
    composite over that plate. Border smoothing, tanh, softmax and the composite are all in
    the graph."""

    def __init__(self, renderer: NeuralRenderer, *, with_plate: bool = False) -> None:
        super().__init__()
        self.renderer = renderer
        self.with_plate = with_plate

    def forward(self, i_orig: torch.Tensor, *plate: torch.Tensor):
        out = self.renderer(i_orig)
        if not self.with_plate:
            return rgba(out)
        return rgba(out), composite(out, plate[0])
