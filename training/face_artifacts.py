"""Turn a face-model training run into the committed artifacts later steps build on.

``write_face_artifacts(data, run, out)`` writes into ``out`` (``artifacts/face/`` for the
default avatar):

* ``mouth.safetensors`` / ``eyes.safetensors`` + ``.json``: each region's whole VAE (encoder and
  decoder, no discriminator), with the training meta and the validation scores. The weights are
  fp16 when the fp16-rounded decoder stays within half a uint8 step (0.5 / 255) of the fp32 one
  on every validation frame's texture, else fp32; the meta records which and the measured error;
* ``params.npz``: the 518-d parameters and visemes of every frame (``face_params.py``), encoded
  with the weights as committed, so anyone re-encoding from the artifacts gets the same values;
* ``scores.md``: the evaluation table (``training/evaluate/face_eval.py``).

With ``docs``, it also writes the side-by-side picture of ground truth and reconstructions and
copies the loss curves there.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image, ImageDraw

from training.checkpoints import save_checkpoint
from training.data.dataset import CaptureDataset
from training.data.face_frames import full_region, load_region, region_array, working_tex
from training.evaluate.face_eval import (
    evaluate_region,
    half_rounded,
    pca_basis,
    scores_json,
    scores_table,
)
from training.face_params import encode_takes, write_params
from training.models.face_vae import REGIONS, FaceVAE, full_from_delta, resize_to
from training.train_face import load_face_model

#: The fp16 weights are kept when they move no texel by more than this (half a uint8 step).
FP16_TOLERANCE = 0.5 / 255.0


@torch.no_grad()
def fp16_error(ds: CaptureDataset, model: FaceVAE, region: str) -> float:
    """Largest |texture(fp16 weights) - texture(fp32 weights)| over the validation frames."""
    _, val_ranges = ds.split()
    val = load_region(ds, val_ranges, region, model.shape)
    tex, b = val.batch(torch.arange(len(val)))
    z, _ = model.encode(tex, b)
    _, a = model.decode_full(z)
    _, h = half_rounded(model).decode_full(z)
    return float((a - h).abs().max())


def write_face_artifacts(
    data: str | Path, run: str | Path, out: str | Path, *, docs: str | Path | None = None
) -> dict[str, Any]:
    """Evaluate the run, write the artifacts (and pictures); returns a summary dict."""
    ds = CaptureDataset(data)
    out = Path(out)
    models, metas = {}, {}
    for region in REGIONS:
        models[region], metas[region] = load_face_model(Path(run) / region)
        if metas[region]["data_hash"] != ds.content_hash:
            raise ValueError(f"{run}/{region} was trained on another dataset than {data}")
    results = {r: evaluate_region(ds, models[r], r) for r in REGIONS}
    summary: dict[str, Any] = {"scores": scores_json(results), "regions": {}}
    shipped = {}
    for region, model in models.items():
        err = fp16_error(ds, model, region)
        half = err <= FP16_TOLERANCE
        shipped[region] = half_rounded(model) if half else model
        meta = {k: v for k, v in metas[region].items() if k not in ("git_commit", "weights_sha256")}
        meta.update(
            eval=scores_json({region: results[region]})[region],
            weights_dtype="float16" if half else "float32",
            fp16_max_abs_error=err,
            decoder_gflop=model.decoder_flops() / 1e9,
            params=sum(p.numel() for p in model.parameters()),
        )
        weights = {f"vae.{k}": v for k, v in model.state_dict().items()}
        save_checkpoint(out, region, weights, meta, dtype=torch.float16 if half else None)
        summary["regions"][region] = {
            k: meta[k] for k in ("weights_dtype", "fp16_max_abs_error", "decoder_gflop", "params",
                                 "train_s", "step")
        }
    write_params(out / "params.npz", ds, encode_takes(ds, shipped))
    (out / "scores.md").write_text(scores_table(results) + "\n")
    if docs is not None:
        docs = Path(docs)
        docs.mkdir(parents=True, exist_ok=True)
        side_by_side(ds, shipped, docs / "reconstruction.jpg")
        for region in REGIONS:
            shutil.copyfile(Path(run) / region / "losses.png", docs / f"losses_{region}.png")
    return summary


@torch.no_grad()
def side_by_side(ds: CaptureDataset, models: dict[str, FaceVAE], path: Path) -> Path:
    """Rows of validation frames; per region: ground truth | VAE | PCA-256, at full size.

    The frames: the widest and the most closed jaw, the highest and the lowest brows."""
    train_ranges, val_ranges = ds.split()
    take, frames = val_ranges[0]
    b = ds.take(take).b[frames]
    picks = sorted({int(np.argmin(b[:, 0])), int(np.argmax(b[:, 0])), int(np.argmax(b[:, 4])),
                    int(np.argmin(b[:, 4]))})
    tiles: list[list[np.ndarray]] = [[] for _ in picks]
    for region, model in models.items():
        train = load_region(ds, train_ranges, region, model.shape)
        mean_small = resize_to(train.mean[None], model.shape)[0]
        basis = pca_basis(train, mean_small, 256)
        for row, f in enumerate(picks):
            i = frames.start + f
            gt = full_region(ds, take, slice(i, i + 1), region)
            small = working_tex(region_array(ds.take(take), region)[i:i + 1], model.shape)
            small = small.float().div_(255.0)
            z, _ = model.encode(small, torch.from_numpy(np.array(b[f:f + 1])).float())
            _, vae = model.decode_full(z)
            delta = ((small - mean_small).flatten(1) @ basis @ basis.T).view_as(small)
            pca = full_from_delta(train.mean, delta)
            for img in (gt[0].permute(1, 2, 0), vae[0], pca[0].permute(1, 2, 0)):
                tiles[row].append((img.numpy() * 255 + 0.5).astype(np.uint8))
    rows = []
    for r in tiles:
        h = max(t.shape[0] for t in r)
        rows.append(np.concatenate([np.pad(t, ((0, h - t.shape[0]), (0, 4), (0, 0)))
                                    for t in r], axis=1))
    header = 18
    sheet = np.concatenate(rows, axis=0)
    canvas = np.full((sheet.shape[0] + header, sheet.shape[1], 3), 255, np.uint8)
    canvas[header:] = sheet
    img = Image.fromarray(canvas)
    draw = ImageDraw.Draw(img)
    x = 0
    for region in models:
        w = tiles[0][0].shape[1] + 4 if region == "mouth" else tiles[0][3].shape[1] + 4
        for label in ("ground truth", "VAE", "PCA-256"):
            draw.text((x + 4, 3), f"{region}: {label}", fill=(0, 0, 0))
            x += w
    img.save(path, quality=88)
    return path
