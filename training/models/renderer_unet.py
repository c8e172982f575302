"""The neural renderer (paper Sec. 3.1): a U-Net that refines the mesh render I_orig.

The network sees I_orig's RGB (its border with the background Gaussian-smoothed, see
``BorderSmooth``) and predicts 6 channels::

    I_corr = tanh(c0..2)                     corrective colour, in [-1, 1] like the images
    (alpha, beta, gamma) = softmax(c3..5)    per-pixel convex weights
    I_out = alpha * I_orig + beta * I_corr + gamma * I_backg
    F = alpha + beta                         the foreground matte

Images are in [-1, 1] inside the network; since alpha + beta + gamma = 1, the composite commutes
with the affine map to [0, 1], so ``composite`` and ``rgba`` work in [0, 1].

For serving, ``rgba`` gives the result ready for any background: colour = (alpha * I_orig +
beta * I_corr) / max(F, eps) and A = F (the foreground un-premultiplied, over which any plate
can be laid: colour * A + plate * (1 - A) is exactly I_out).

``head="direct"`` is the paper's ablation without the explicit beta weighting (Fig. 8): the
network predicts the foreground colour C = tanh(c0..2) itself and a 2-way softmax (F, gamma),
I_out = F * C + gamma * I_backg; nothing ties C to I_orig.

Architecture (``FEASIBILITY.md`` section 3): ``levels`` resolution levels; each level is
2 x [conv3x3 + ReLU] with ``filters * 2^level`` channels (capped at ``max_filters``); down by
max-pooling with ``factor``; up by a nearest resize to the skip's size, conv3x3 + ReLU, concat
with the skip, 2 x [conv3x3 + ReLU]; a 1x1 conv to the output channels.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

HEADS = ("weights", "direct")
EPS = 1e-4


def _double_conv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1), nn.ReLU(inplace=True),
    )  # fmt: skip


class UNet(nn.Module):
    """The U-Net body: (B, in, H, W) -> (B, out, H, W) raw channels.

    Args:
        levels: resolution levels (paper: 5, i.e. 4 down-sampling steps).
        filters: channels at the first level (paper: 64).
        factor: spatial down-sampling per level (paper: 4).
        max_filters: cap of the per-level width (0: none).
        space_to_depth: 1, or a block size s: the input is folded into s^2 times the channels
            at 1/s the resolution (pixel unshuffle) before the first level and the output
            unfolded after the head, so every level runs on s^2 fewer pixels (the lighter
            tiers of the cpu profile, docs/performance.md).
    """

    def __init__(self, in_channels: int, out_channels: int, *, levels: int, filters: int,
                 factor: int, max_filters: int = 0, space_to_depth: int = 1) -> None:
        super().__init__()
        if levels < 2 or filters < 1 or factor < 2 or space_to_depth < 1:
            raise ValueError(f"a U-Net needs levels >= 2, filters >= 1, factor >= 2, "
                             f"space_to_depth >= 1; got {levels}, {filters}, {factor}, "
                             f"{space_to_depth}")
        self.s2d = space_to_depth
        in_channels, out_channels = in_channels * self.s2d**2, out_channels * self.s2d**2
        widths = [filters * 2**k for k in range(levels)]
        if max_filters:
            widths = [min(w, max_filters) for w in widths]
        self.factor = factor
        self.size_multiple = self.s2d * factor ** (levels - 1)
        """Frame sizes divisible by this take the constant-factor up-sampling path."""
        self.down = nn.ModuleList()
        cin = in_channels
        for w in widths:
            self.down.append(_double_conv(cin, w))
            cin = w
        self.up_conv = nn.ModuleList()
        self.up_block = nn.ModuleList()
        for k in range(levels - 2, -1, -1):
            self.up_conv.append(nn.Sequential(nn.Conv2d(widths[k + 1], widths[k], 3, padding=1),
                                              nn.ReLU(inplace=True)))
            self.up_block.append(_double_conv(2 * widths[k], widths[k]))
        self.head = nn.Conv2d(widths[0], out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.s2d > 1:
            x = F.pixel_unshuffle(x, self.s2d)
        skips = []
        for k, block in enumerate(self.down):
            if k:
                x = F.max_pool2d(x, self.factor, ceil_mode=True)
            x = block(x)
            skips.append(x)
        # Sizes that divide evenly (multiples of ``size_multiple``) up-sample by the constant
        # factor, which onnxruntime keeps in its blocked NCHWc layout (3 ms of 27 at 256^2);
        # any other size resizes to the skip's size. Both are the same nearest resize. An
        # exported graph always takes the constant path (the exporter checks the size).
        if torch.jit.is_tracing():
            even = True
        else:
            h, w = skips[0].shape[-2:]
            step = self.size_multiple // self.s2d
            even = h % step == 0 and w % step == 0
        for conv, block, skip in zip(self.up_conv, self.up_block, reversed(skips[:-1]),
                                     strict=True):
            if even:
                x = F.interpolate(x, scale_factor=float(self.factor), mode="nearest")
            else:
                x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
            x = conv(x)
            x = block(torch.cat([x, skip], dim=1))
        x = self.head(x)
        return F.pixel_shuffle(x, self.s2d) if self.s2d > 1 else x


def gaussian_kernel(sigma: float) -> torch.Tensor:
    """A normalized 1D Gaussian of radius ceil(3 sigma)."""
    r = max(1, math.ceil(3 * sigma))
    t = torch.arange(-r, r + 1, dtype=torch.float32)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    return k / k.sum()


class BorderSmooth(nn.Module):
    """Gaussian-smooths the mesh render where the head meets the background (paper Sec. 3.1:
    against flicker of the hard raster edge). The raster's RGBA (alpha = the binary mask) is
    blurred premultiplied; within the band where the blurred mask is neither 0 nor 1 the RGB is
    the blurred one over black, elsewhere it is unchanged. Part of the exported graph, so serving
    sees the same input as training.
    """

    def __init__(self, sigma: float = 1.0) -> None:
        super().__init__()
        k = gaussian_kernel(sigma)
        self.radius = k.numel() // 2
        # Separable, depthwise over (RGB premultiplied, alpha): fixed shapes for the exporter.
        self.register_buffer("kx", k.view(1, 1, 1, -1).repeat(4, 1, 1, 1), persistent=False)
        self.register_buffer("ky", k.view(1, 1, -1, 1).repeat(4, 1, 1, 1), persistent=False)

    def forward(self, rgba: torch.Tensor) -> torch.Tensor:
        """(B, 4, H, W) in [0, 1] -> (B, 3, H, W) the network's colour input in [0, 1]."""
        r = self.radius
        rgb, a = rgba[:, :3], rgba[:, 3:4]
        x = torch.cat([rgb * a, a], dim=1)
        x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), self.kx, groups=4)
        x = F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), self.ky, groups=4)
        band = (4.0 * x[:, 3:4] * (1.0 - x[:, 3:4])).clamp(0.0, 1.0)  # 1 at the edge, 0 away
        return rgb * a * (1.0 - band) + x[:, :3] * band


class NeuralRenderer(nn.Module):
    """Border smoothing + U-Net + the output head (``HEADS``).

    ``forward`` takes the raster RGBA in [0, 1] and returns a dict with ``i_corr`` (weights
    head: the corrective colour; direct head: the foreground colour), ``alpha``, ``beta``,
    ``gamma`` (direct head: alpha = F, beta = 0), all in [0, 1] except ``i_corr_raw`` (tanh,
    [-1, 1]), ``i_in`` (the smoothed input colour) and ``base`` (what alpha weighs: I_orig for
    the weights head, C for the direct head).
    """

    def __init__(self, *, levels: int, filters: int, factor: int, max_filters: int = 0,
                 head: str = "weights", border_sigma: float = 1.0,
                 space_to_depth: int = 1) -> None:
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"unknown renderer head {head!r}; choose one of {', '.join(HEADS)}")
        self.head = head
        self.smooth = BorderSmooth(border_sigma)
        out = 6 if head == "weights" else 5
        self.unet = UNet(3, out, levels=levels, filters=filters, factor=factor,
                         max_filters=max_filters, space_to_depth=space_to_depth)
        self.bf16 = False
        """Run the U-Net body (only) under bf16 autocast: set by the trainer on AMX CPUs; the
        smoothing, the head and the losses stay fp32."""

    def forward(self, rgba: torch.Tensor) -> dict[str, torch.Tensor]:
        i_in = self.smooth(rgba)
        x = i_in * 2.0 - 1.0
        if self.bf16:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                y = self.unet(x.contiguous(memory_format=torch.channels_last))
        else:
            y = self.unet(x)
        y = y.float()
        corr = torch.tanh(y[:, :3])
        w = channel_softmax(y[:, 3:])
        if self.head == "weights":
            alpha, beta, gamma = w[:, 0:1], w[:, 1:2], w[:, 2:3]
        else:
            alpha, gamma = w[:, 0:1], w[:, 1:2]
            beta = torch.zeros_like(alpha)
        i_corr = (corr + 1.0) * 0.5
        base = i_in if self.head == "weights" else i_corr  # what alpha weighs
        return {"i_in": i_in, "i_corr_raw": corr, "i_corr": i_corr, "base": base,
                "alpha": alpha, "beta": beta, "gamma": gamma}


def channel_softmax(y: torch.Tensor) -> torch.Tensor:
    """Softmax over the few channels of (B, C, H, W), written with per-channel slices: the
    same values as ``torch.softmax(y, 1)``, but onnxruntime runs it as elementwise ops instead
    of a Softmax over a strided axis (3 ms of 27 per 256^2 frame)."""
    parts = [y[:, k:k + 1] for k in range(y.shape[1])]
    top = parts[0]
    for p in parts[1:]:
        top = torch.maximum(top, p)
    exps = [torch.exp(p - top) for p in parts]
    total = exps[0]
    for e in exps[1:]:
        total = total + e
    return torch.cat([e / total for e in exps], dim=1)


def foreground(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """F = alpha + beta (paper eq. 3); for the direct head F is its foreground weight."""
    return out["alpha"] + out["beta"]


def premultiplied(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """alpha * I_orig + beta * I_corr (weights head) or F * C (direct head), in [0, 1]."""
    return out["alpha"] * out["base"] + out["beta"] * out["i_corr"]


def composite(out: dict[str, torch.Tensor], i_backg: torch.Tensor) -> torch.Tensor:
    """I_out = alpha * I_orig + beta * I_corr + gamma * I_backg (paper eq. 1), in [0, 1]."""
    return premultiplied(out) + out["gamma"] * i_backg


def rgba(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, 4, H, W): colour = premultiplied / max(F, eps), A = F; ready for any background."""
    f = foreground(out)
    colour = premultiplied(out) / f.clamp_min(EPS)
    return torch.cat([colour.clamp(0.0, 1.0), f], dim=1)


def renderer_flops(model: nn.Module, size: int) -> int:
    """FLOPs (2 x multiply-adds of every conv, hooks on a batch-1 forward) of one size^2 frame."""
    macs = [0]

    def hook(mod: nn.Conv2d, _inp, out: torch.Tensor) -> None:
        k = mod.kernel_size[0] * mod.kernel_size[1]
        macs[0] += out[0].numel() * (mod.in_channels // mod.groups) * k

    convs = [m for m in model.modules() if isinstance(m, nn.Conv2d)]
    handles = [m.register_forward_hook(hook) for m in convs]
    try:
        with torch.no_grad():
            model(torch.zeros(1, 4, size, size))
    finally:
        for h in handles:
            h.remove()
    return 2 * macs[0]


def parameter_count(model: nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in model.parameters())
