"""The neural renderer's losses (paper Sec. 3.1 and 3.1.1, eq. 2-6).

E = w_vgg E_vgg + w_adv E_adv + w_pri E_pri + w_bin E_bin + w_reg E_reg (+ w_clear E_clear), with
w_bin and w_adv 0 for the first ``ramp_start`` steps and ramped linearly to their value by
``ramp_end`` (``ramped``).

E_clear is ours, not the paper's: the L1 of F outside the dilated raster mask. The prior's
squared term there has a gradient of 2F, which vanishes on a faint haze that the composite over
the plate does not show (F = 0.05 costs 0.0025), so a 6500-step run left F near 12/255 over the
whole background (docs/renderer.md, "The clear background").

The perceptual term E_vgg is VGG-16 features (Johnson et al. 2016) when a torchvision-layout
VGG-16 weights file is configured (``VGGPerceptual``). No pretrained weights can be downloaded
here, so without one it is the stated substitute ``PyramidSSIM``: 0.84 (1 - SSIM) + 0.16 L1
averaged over a 4-level image pyramid (SSIM of the luma; the mix of Zhao et al. 2017, "Loss
Functions for Image Restoration with Neural Networks"). Neither downloads anything; the run's
meta records which one was used (``perceptual``).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from training.models.renderer_unet import gaussian_kernel

#: torchvision's ``vgg16().features`` up to relu4_3: (conv out channels or "M" for max-pool).
_VGG16 = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512)
_VGG_TAPS = (3, 8, 15, 22)  # relu1_2, relu2_2, relu3_3, relu4_3 in the features Sequential
_LUMA = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def ramped(step: int, target: float, start: int, end: int) -> float:
    """0 before ``start``, linear to ``target`` at ``end``, then ``target`` (paper: w_bin and
    w_adv, from iteration 5000 to 6000)."""
    if step < start:
        return 0.0
    if step >= end or end <= start:
        return float(target)
    return float(target) * (step - start) / (end - start)


class VGGPerceptual(nn.Module):
    """L1 between VGG-16 relu1_2 / relu2_2 / relu3_3 / relu4_3 features of output and target.

    Args:
        weights: a torchvision VGG-16 state dict file (``.pth`` or ``.safetensors``) with keys
            ``features.N.weight`` / ``features.N.bias`` (the ``classifier.*`` keys are ignored).

    Raises:
        FileNotFoundError: no such file. KeyError: a features layer is missing.
    """

    name = "vgg16"

    def __init__(self, weights: str | Path) -> None:
        super().__init__()
        path = Path(weights)
        if not path.is_file():
            raise FileNotFoundError(f"VGG-16 weights file {path} does not exist")
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(path)
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
        layers: list[nn.Module] = []
        cin = 3
        for v in _VGG16:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers += [nn.Conv2d(cin, v, 3, padding=1), nn.ReLU(inplace=False)]
                cin = v
        self.features = nn.Sequential(*layers)
        wanted = {k: v for k, v in state.items() if k.startswith("features.")}
        self.load_state_dict(wanted, strict=True)
        self.requires_grad_(False).eval()
        self.register_buffer("mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), False)
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), False)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Images (B, 3, H, W) in [0, 1] -> the mean feature L1 over the four taps."""
        h = torch.cat([x, y]).sub(self.mean).div(self.std)
        loss = x.new_zeros(())
        for i, layer in enumerate(self.features):
            h = layer(h)
            if i in _VGG_TAPS:
                a, b = h.chunk(2)
                loss = loss + (a - b).abs().mean()
        return loss / len(_VGG_TAPS)


@lru_cache(maxsize=16)
def _blur_matrix(n: int, sigma: float) -> torch.Tensor:
    """(n, n) Gaussian blur with reflect borders as a banded matrix: a separable blur is two
    matmuls, which on a CPU run several times faster than depthwise convs."""
    k = gaussian_kernel(sigma)
    r = k.numel() // 2
    idx = torch.arange(n)
    m = torch.zeros(n, n)
    for o in range(-r, r + 1):
        j = (idx + o).abs()
        j = torch.where(j >= n, 2 * n - 2 - j, j).clamp(0, n - 1)
        m.index_put_((idx, j), k[o + r].expand(n), accumulate=True)
    return m


def ssim(x: torch.Tensor, y: torch.Tensor, *, sigma: float = 1.5) -> torch.Tensor:
    """Mean SSIM (Wang et al. 2004) of images in [0, 1] with a Gaussian window (radius
    3 sigma, reflect borders, so any size works); computed in fp32."""
    x, y = x.float(), y.float()
    h, w = x.shape[-2:]
    bh, bw = _blur_matrix(h, sigma).to(x.device), _blur_matrix(w, sigma).to(x.device)
    c = x.shape[1]
    maps = bh @ torch.cat([x, y, x * x, y * y, x * y], 1) @ bw.T
    mx, my, xx, yy, xy = maps.split(c, dim=1)
    vx, vy, cxy = xx - mx * mx, yy - my * my, xy - mx * my
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return s.mean()


class PyramidSSIM(nn.Module):
    """The download-free perceptual substitute: 0.84 (1 - SSIM of the luma) + 0.16 L1 of the
    RGB per pyramid level (full, 1/2, 1/4, 1/8 by 2x2 average pooling), averaged over the
    levels. SSIM on luma (Rec. 601 weights) as Wang et al. define it: a third of the cost of
    per-channel SSIM, which was a third of a training step."""

    name = "pyramid-ssim-l1"

    def __init__(self, levels: int = 4) -> None:
        super().__init__()
        self.levels = levels

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        loss = x.new_zeros((), dtype=torch.float32)
        for k in range(self.levels):
            if k:
                if min(x.shape[-2:]) < 16:
                    break
                x, y = F.avg_pool2d(x, 2), F.avg_pool2d(y, 2)
            lx, ly = (_LUMA.to(x.device) * x).sum(1, True), (_LUMA.to(y.device) * y).sum(1, True)
            loss = loss + 0.84 * (1.0 - ssim(lx, ly)) + 0.16 * (x.float() - y.float()).abs().mean()
        return loss / self.levels


def perceptual_loss(vgg_weights: str | Path | None) -> nn.Module:
    """``VGGPerceptual(vgg_weights)`` when a file is given, else ``PyramidSSIM``."""
    return VGGPerceptual(vgg_weights) if vgg_weights else PyramidSSIM()


def _max_filter(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Square max filter of radius ``r``, separable (ten times faster than one 2D max-pool)."""
    k = 2 * r + 1
    return F.max_pool2d(F.max_pool2d(mask, (1, k), 1, (0, r)), (k, 1), 1, (r, 0))


def eroded_dilated(mask: torch.Tensor, erode: int, dilate: int) -> tuple[torch.Tensor, ...]:
    """(M_e, M_d): the binary raster mask (B, 1, H, W) eroded and dilated by square kernels of
    radius ``erode`` and ``dilate`` pixels."""
    m_d = _max_filter(mask, dilate) if dilate else mask
    m_e = 1.0 - _max_filter(1.0 - mask, erode) if erode else mask
    return m_e, m_d


def mask_prior(f: torch.Tensor, m_e: torch.Tensor, m_d: torch.Tensor) -> torch.Tensor:
    """E_pri = |F o M_e - M_e|^2 + |F o (1 - M_d)|^2 (paper eq. 4), mean per pixel."""
    return ((f * m_e - m_e).square() + (f * (1.0 - m_d)).square()).mean()


def background_clear(f: torch.Tensor, m_d: torch.Tensor) -> torch.Tensor:
    """E_clear = |F o (1 - M_d)|_1, mean per pixel: the L1 form of the prior's outer term, whose
    pull toward 0 does not fade as F does."""
    return (f * (1.0 - m_d)).abs().mean()


def binarization(f: torch.Tensor) -> torch.Tensor:
    """E_bin (paper eq. 5): |F - 1| where F > 0.5, |F| where F < 0.5, mean per pixel."""
    return torch.where(f > 0.5, (f - 1.0).abs(), f.abs()).mean()
