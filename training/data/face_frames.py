"""The face model's training data: per-frame region textures (at the VAE's working size) and
blendshape weights, held in memory as uint8 so a CPU run never waits on the disk.

The dataset stores each region at its atlas-rectangle size (mouth 168x352, eyes 144x448 on
the default head); ``load_region`` reads the frame ranges through ``CaptureDataset`` in chunks
and downscales them once with an antialiased bilinear filter. Full-size crops for evaluation
come straight from the memory-mapped take (``full_region``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from training.data.dataset import CaptureDataset
from training.models.face_vae import REGIONS, resize_to, to_unit

_CHUNK = 256


@dataclass(frozen=True)
class RegionFrames:
    """One region's frames.

    Attributes:
        tex: (N, 3, h, w) uint8 at the working size.
        b: (N, 6) float32 blendshape weights.
        index: (N, 2) int64 (take number in the dataset, frame) of each row.
        mean: (3, H, W) float32 in [0, 1]: the mean texture at the full rectangle size.
    """

    tex: torch.Tensor
    b: torch.Tensor
    index: np.ndarray
    mean: torch.Tensor

    def __len__(self) -> int:
        return int(self.b.shape[0])

    def batch(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(tex float (B, 3, h, w) in [0, 1], b (B, 6)) of ``rows``."""
        return self.tex[rows].float().div_(255.0), self.b[rows]


def region_array(take, region: str) -> np.ndarray:
    """The (T, H, W, 3) uint8 memory map of ``region`` in a take."""
    if region not in REGIONS:
        raise ValueError(f"unknown face region {region!r}; regions: {', '.join(REGIONS)}")
    return take.mouth if region == "mouth" else take.eyes


def full_region(ds: CaptureDataset, take: str, frames: slice, region: str) -> torch.Tensor:
    """(N, 3, H, W) float in [0, 1]: the region at its full rectangle size."""
    crop = region_array(ds.take(take), region)[frames]
    return to_unit(torch.from_numpy(np.array(crop)))


def working_tex(crops: np.ndarray, shape: tuple[int, int]) -> torch.Tensor:
    """(N, H, W, 3) uint8 crops -> (N, 3, h, w) uint8 at the working size: the one downscale
    that training, evaluation and the encoding pass all see."""
    small = resize_to(to_unit(torch.from_numpy(np.array(crops))), shape)
    return small.mul_(255.0).round_().clamp_(0, 255).to(torch.uint8)


def load_region(
    ds: CaptureDataset,
    ranges: Sequence[tuple[str, slice]],
    region: str,
    shape: tuple[int, int],
) -> RegionFrames:
    """Load ``region`` of the frame ``ranges`` (``ds.split()`` output) at working size ``shape``."""
    texs, bs, index = [], [], []
    total: torch.Tensor | None = None
    for name, frames in ranges:
        take = ds.take(name)
        src = region_array(take, region)
        start, stop, _ = frames.indices(take.n_frames)
        for i in range(start, stop, _CHUNK):
            j = min(i + _CHUNK, stop)
            texs.append(working_tex(src[i:j], shape))
            part = torch.from_numpy(np.array(src[i:j])).sum(dim=0, dtype=torch.float64)
            total = part if total is None else total + part
        bs.append(torch.from_numpy(np.array(take.b[start:stop])))
        t = ds.take_names.index(name)
        index.append(np.stack([np.full(stop - start, t), np.arange(start, stop)], axis=1))
    if not texs:
        raise ValueError("no frames to load: the frame ranges are empty")
    n = sum(len(t) for t in texs)
    mean = (total / (255.0 * n)).permute(2, 0, 1).float()  # (3, H, W)
    return RegionFrames(torch.cat(texs), torch.cat(bs).float(), np.concatenate(index), mean)
