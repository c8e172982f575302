"""Export-only modules: the part of a trained model that goes into the bundle, with the I/O the
runtime's contract names (STYLE.md section 1: ``exporters/wrappers.py``)."""

from __future__ import annotations

import torch
from torch import nn

from training.models.face_vae import FaceVAE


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
