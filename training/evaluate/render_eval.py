"""Evaluation of the neural renderer (paper Sec. 3.1, Fig. 4 and Fig. 8) on held-out data.

Two held-out sets: the validation frames (the first 500 of take 3) from every training camera,
and the same frames from a camera angle no training camera has (``render_pairs.heldout_view``).
Per set and model:

* PSNR and SSIM (pytorch-msssim, Gaussian window 11, sigma 1.5) of I_out against the captured
  frame, beside the **raw raster baseline**: I_orig composited over the plate by its binary mask;
* the matte: IoU of F > 0.5 with the ground-truth mask, and mean |F - true mask| (the baseline:
  the raster mask itself).

``figure_rows`` draws the paper's Fig. 4 (beta, F, I_orig, I_out, captured) and
``matte_figure`` compares the mattes of several models (Fig. 8).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np
import torch
from PIL import Image, ImageDraw
from pytorch_msssim import ssim as gaussian_ssim

from training.models.renderer_unet import NeuralRenderer, composite, foreground
from training.train_renderer import to_tensor

#: (I_orig RGBA u8, captured RGB u8, plate RGB u8, true mask bool) of a batch of rows.
Loader = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
_BATCH = 16


def _psnr(a: torch.Tensor, b: torch.Tensor) -> list[float]:
    mse = (a - b).square().mean(dim=(1, 2, 3)).clamp_min(1e-10)
    return [10.0 * math.log10(1.0 / float(e)) for e in mse]


def _ssim(a: torch.Tensor, b: torch.Tensor) -> list[float]:
    return gaussian_ssim(a, b, data_range=1.0, size_average=False).tolist()


class _Scores:
    def __init__(self) -> None:
        self.psnr: list[float] = []
        self.ssim: list[float] = []
        self.matte: dict[str, list[float]] = {}
        """suffix ("" or "_true") -> [intersection, union, sum |F - mask|, pixels]."""

    def add(self, image: torch.Tensor, target: torch.Tensor, matte: torch.Tensor,
            masks: dict[str, torch.Tensor]) -> None:
        self.psnr += _psnr(image, target)
        self.ssim += _ssim(image, target)
        fg = matte > 0.5
        for suffix, true in masks.items():
            acc = self.matte.setdefault(suffix, [0.0, 0.0, 0.0, 0.0])
            acc[0] += float((fg & true).sum())
            acc[1] += float((fg | true).sum())
            acc[2] += float((matte - true.float()).abs().sum())
            acc[3] += true.numel()

    def result(self) -> dict[str, float]:
        out = {"psnr": float(np.mean(self.psnr)), "ssim": float(np.mean(self.ssim)),
               "frames": len(self.psnr)}
        for suffix, (inter, union, err, pixels) in self.matte.items():
            out[f"iou{suffix}"] = inter / max(union, 1.0)
            out[f"matte_l1{suffix}"] = err / max(pixels, 1.0)
        return out


@torch.no_grad()
def evaluate_set(models: dict[str, NeuralRenderer], load: Loader, n: int, *,
                 mattes: Callable[[np.ndarray], np.ndarray] | None = None,
                 ) -> dict[str, dict[str, float]]:
    """Scores of every model and of the raw raster baseline (key ``raster``) over rows 0..n-1.
    ``mattes`` (rows -> (B, H, W) bool) are a second set of true masks, the shoot's own where
    the loader's are estimated: their IoU and L1 are ``iou_true`` and ``matte_l1_true``."""
    scores = {name: _Scores() for name in ["raster", *models]}
    for m in models.values():
        m.eval()
    for i in range(0, n, _BATCH):
        rows = np.arange(i, min(i + _BATCH, n))
        iorig_u8, frames_u8, plates_u8, true = load(rows)
        iorig, frames, plates = to_tensor(iorig_u8), to_tensor(frames_u8), to_tensor(plates_u8)
        masks = {"": torch.from_numpy(np.asarray(true, bool))}
        if mattes is not None:
            masks["_true"] = torch.from_numpy(np.asarray(mattes(rows), bool))
        mask = iorig[:, 3:4]
        raw = iorig[:, :3] * mask + plates * (1.0 - mask)
        scores["raster"].add(raw, frames, mask[:, 0], masks)
        for name, model in models.items():
            out = model(iorig)
            scores[name].add(composite(out, plates).clamp(0, 1), frames, foreground(out)[:, 0],
                             masks)
    return {name: s.result() for name, s in scores.items()}


def scores_table(results: dict[str, dict[str, dict[str, float]]], labels: dict[str, str]) -> str:
    """Markdown table: one row per (set, model)."""
    lines = ["| held-out set | model | PSNR (dB) | SSIM | matte IoU | mean abs(F - mask) |",
             "|---|---|---|---|---|---|"]
    for set_name, per_model in results.items():
        for name, r in per_model.items():
            lines.append(f"| {set_name} | {labels.get(name, name)} | {r['psnr']:.2f} | "
                         f"{r['ssim']:.4f} | {r['iou']:.4f} | {r['matte_l1']:.4f} |")
    return "\n".join(lines) + "\n"


def _u8(t: torch.Tensor) -> np.ndarray:
    """(3|1, H, W) in [0, 1] -> (H, W, 3) uint8."""
    t = t.clamp(0, 1)
    if t.shape[0] == 1:
        t = t.repeat(3, 1, 1)
    return (t.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)


@torch.no_grad()
def figure_rows(model: NeuralRenderer, samples: Iterable[tuple[str, np.ndarray, np.ndarray,
                np.ndarray]], *, scale: int = 1) -> Image.Image:
    """Fig. 4: per sample (label, I_orig RGBA, captured, plate) a row of beta, F, I_orig,
    I_out and the captured frame."""
    cols = ("beta", "F", "I_orig", "I_out", "captured")
    tiles = []
    for label, iorig_u8, frame_u8, plate_u8 in samples:
        iorig = to_tensor(iorig_u8[None])
        out = model.eval()(iorig)
        i_out = composite(out, to_tensor(plate_u8[None]))
        row = [_u8(out["beta"][0]), _u8(foreground(out)[0]), _u8(out["i_in"][0]),
               _u8(i_out[0]), frame_u8]
        tiles.append((label, row))
    return _sheet(tiles, cols, scale)


@torch.no_grad()
def matte_figure(models: dict[str, NeuralRenderer], labels: dict[str, str],
                 samples: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
                 *, scale: int = 1) -> Image.Image:
    """Fig. 8: per sample a row with each model's matte F, then the raster mask and the true
    mask."""
    cols = (*[labels.get(n, n) for n in models], "raster mask", "true mask")
    tiles = []
    for label, iorig_u8, _, true in samples:
        iorig = to_tensor(iorig_u8[None])
        row = [_u8(foreground(m.eval()(iorig))[0]) for m in models.values()]
        row.append(np.repeat(iorig_u8[..., 3:4], 3, axis=2))
        row.append(np.repeat((np.asarray(true, np.uint8) * 255)[..., None], 3, axis=2))
        tiles.append((label, row))
    return _sheet(tiles, cols, scale)


def _sheet(tiles: list[tuple[str, list[np.ndarray]]], cols: tuple[str, ...],
           scale: int) -> Image.Image:
    h, w = tiles[0][1][0].shape[:2]
    h, w = h * scale, w * scale
    top, left = 18, 110
    sheet = Image.new("RGB", (left + w * len(cols), top + h * len(tiles)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for c, name in enumerate(cols):
        draw.text((left + c * w + 4, 3), name, fill=(0, 0, 0))
    for r, (label, row) in enumerate(tiles):
        draw.text((4, top + r * h + h // 2 - 6), label, fill=(0, 0, 0))
        for c, img in enumerate(row):
            im = Image.fromarray(img)
            if scale != 1:
                im = im.resize((w, h), Image.NEAREST)
            sheet.paste(im, (left + c * w, top + r * h))
    return sheet
