"""Evaluate the face model on the validation frames (take 3, the first 500), beside baselines
measured in the same run, so that its numbers mean something.

Every method is scored on what the runtime would upload: the texture at the full atlas
rectangle size, against the captured one. Rows, per region:

* ``mean texture``: the training frames' mean (full size);
* ``PCA-256``: a linear autoencoder with the VAE's latent size, fit on the training frames at
  the working size (randomized SVD), the strong baseline;
* ``resize only``: the ground truth down to the working size and back: the bound that the
  working resolution alone puts on any model at that size.

Like the VAE's decoder, PCA and "resize only" go from the working size to the full one as the
full-size mean plus the resized offset from it (``full_from_delta``), so all methods share the
path and differ only in the offset they produce.
* ``VAE``: encoder mean -> decoder, with fp32 weights and with the weights rounded to fp16.

Texture L1 (mean absolute error in [0, 1] units), PSNR (dB, the mean over frames) and SSIM
(pytorch-msssim, 11-px Gaussian window), and the RMSE of the blendshape weights the region owns
(the baseline for b is the training mean).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
from pytorch_msssim import ssim

from training.data.dataset import CaptureDataset
from training.data.face_frames import RegionFrames, full_region, load_region
from training.models.face_vae import FaceVAE, full_from_delta, resize_to

_CHUNK = 50


@dataclass(frozen=True)
class TextureScores:
    """One method's scores on one region (``b_rmse`` is None where the method has no b)."""

    l1: float
    psnr_db: float
    ssim: float
    b_rmse: float | None = None


def texture_scores(pred: torch.Tensor, target: torch.Tensor) -> tuple[float, float, float]:
    """Sums over frames of (L1, PSNR, SSIM) for (N, 3, H, W) images in [0, 1]."""
    pred, target = pred.clamp(0, 1), target.clamp(0, 1)
    l1 = (pred - target).abs().mean(dim=(1, 2, 3))
    mse = (pred - target).square().mean(dim=(1, 2, 3)).clamp_min(1e-10)
    psnr = 10.0 * torch.log10(1.0 / mse)
    s = ssim(pred, target, data_range=1.0, size_average=False)
    return float(l1.sum()), float(psnr.sum()), float(s.sum())


def _score(
    ds: CaptureDataset,
    val_ranges: list[tuple[str, slice]],
    region: str,
    predict: Callable[[int, int, torch.Tensor], torch.Tensor],
) -> tuple[float, float, float]:
    """Mean scores of ``predict(start, stop, target_full) -> full-size prediction`` over the
    validation frames, in chunks (row indices count over all validation ranges)."""
    sums, n, row = [0.0, 0.0, 0.0], 0, 0
    for take, frames in val_ranges:
        start, stop, _ = frames.indices(ds.take(take).n_frames)
        for i in range(start, stop, _CHUNK):
            j = min(i + _CHUNK, stop)
            target = full_region(ds, take, slice(i, j), region)
            pred = predict(row, row + (j - i), target)
            for k, v in enumerate(texture_scores(pred, target)):
                sums[k] += v
            n += j - i
            row += j - i
    return sums[0] / n, sums[1] / n, sums[2] / n


def pca_basis(frames: RegionFrames, center: torch.Tensor, k: int) -> torch.Tensor:
    """(D, k): the top-k principal directions of the training textures (working size,
    flattened) about ``center`` (3, h, w), by randomized SVD."""
    x = (frames.tex.float().div_(255.0) - center).flatten(1)  # (N, D)
    torch.manual_seed(0)
    _, _, v = torch.svd_lowrank(x, q=min(k, *x.shape), niter=4)
    return v


def half_rounded(model: FaceVAE) -> FaceVAE:
    """A copy of ``model`` whose weights and float buffers (the mean texture) went through
    fp16: exactly what an fp16 artifact loads as."""
    m = copy.deepcopy(model)
    with torch.no_grad():
        for t in (*m.parameters(), *m.buffers()):
            if t.is_floating_point():
                t.copy_(t.half().float())
    return m.eval()


@torch.no_grad()
def evaluate_region(
    ds: CaptureDataset, model: FaceVAE, region: str, *, pca_k: int = 256
) -> dict[str, TextureScores]:
    """Method name -> scores on the validation frames of ``region``."""
    train_ranges, val_ranges = ds.split()
    shape = model.shape
    train = load_region(ds, train_ranges, region, shape)
    val = load_region(ds, val_ranges, region, shape)
    mask = model.b_mask.bool()
    val_tex, val_b = val.batch(torch.arange(len(val)))

    def b_rmse(b_hat: torch.Tensor) -> float:
        return math.sqrt(float((b_hat - val_b)[:, mask].square().mean()))

    out: dict[str, TextureScores] = {}
    mean_full, mean_small = train.mean, resize_to(train.mean[None], shape)[0]

    def residual(small: torch.Tensor) -> torch.Tensor:  # the decoder's path to full size
        return full_from_delta(mean_full, small - mean_small)

    out["mean texture"] = TextureScores(
        *_score(ds, val_ranges, region, lambda a, b, t: mean_full.expand(b - a, -1, -1, -1)),
        b_rmse=b_rmse(train.b.mean(dim=0, keepdim=True).expand_as(val_b)),
    )
    basis = pca_basis(train, mean_small, pca_k)
    flat = (val_tex - mean_small).flatten(1)
    pca = ((flat @ basis) @ basis.T).view_as(val_tex) + mean_small
    out[f"PCA-{pca_k}"] = TextureScores(
        *_score(ds, val_ranges, region, lambda a, b, t: residual(pca[a:b]))
    )
    out["resize only"] = TextureScores(
        *_score(ds, val_ranges, region, lambda a, b, t: residual(val_tex[a:b]))
    )
    for name, m in (("VAE", model.eval()), ("VAE fp16 weights", half_rounded(model))):
        z, _ = m.encode(val_tex, val_b)
        b_hat, tex_hat = m.decode_full(z)
        tex_hat = tex_hat.permute(0, 3, 1, 2)
        out[name] = TextureScores(
            *_score(ds, val_ranges, region, lambda a, b, t, x=tex_hat: x[a:b]), b_rmse=b_rmse(b_hat)
        )
    return out


def scores_table(results: dict[str, dict[str, TextureScores]]) -> str:
    """A markdown table of ``region -> method -> scores``."""
    lines = [
        "| region | method | L1 | PSNR (dB) | SSIM | b RMSE (owned) |",
        "|---|---|---|---|---|---|",
    ]
    for region, rows in results.items():
        for method, s in rows.items():
            b = "" if s.b_rmse is None else f"{s.b_rmse:.4f}"
            lines.append(
                f"| {region} | {method} | {s.l1:.4f} | {s.psnr_db:.2f} | {s.ssim:.4f} | {b} |"
            )
    return "\n".join(lines)


def scores_json(results: dict[str, dict[str, TextureScores]]) -> dict:
    """``results`` as JSON-ready data."""
    return {r: {m: asdict(s) for m, s in rows.items()} for r, rows in results.items()}
