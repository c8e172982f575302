"""Train a lighter quality tier of the neural renderer by distillation from the bundle's own.

The cpu profile's full renderer (5 levels, 16 filters, factor 4; 2.53 GFLOP per 256² frame) is
too slow for real time on an AVX2-only CPU (docs/performance.md). The lighter tier is the same
design behind a pixel unshuffle (``RendererNetConfig.space_to_depth``): every level runs on a
quarter of the pixels, 0.68 GFLOP per frame. It learns from the full renderer itself: the
runtime's decoders and rasterizer draw I_orig from the captured takes' face parameters
(``artifacts/face/params.npz``, exactly what serving rasterizes, at the bundle's camera), the
full renderer's RGBA is the target, and the loss is L1 on the premultiplied colour and on the
matte. So the tier needs no capture data beyond what the bundle was built from, and what it is
measured against is what the full tier would show (``evaluate``: PSNR over the bundle's plate
and the matte's mean error on the held-out frames, the first 500 of the validation take).

A run directory holds the checkpoint ``last`` (weights, optimizer, step: it resumes) and, when
done, the fp16 ``renderer`` artifact that ``load_renderer`` and the exporter read.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from training.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from training.configs import RendererNetConfig, RendererTrainConfig, to_dict
from training.models.renderer_unet import NeuralRenderer, parameter_count, renderer_flops, rgba

LIGHT_NET = RendererNetConfig(levels=4, filters=16, factor=4, space_to_depth=2)
"""The ``light`` tier: 0.68 GFLOP per 256² frame, about a third of the full tier's time."""
CHECKPOINT = "last"


def render_pairs(bundle: str | Path, params: str | Path, *, every: int = 2,
                 holdout: int = 500) -> dict[str, np.ndarray]:
    """I_orig and the full renderer's RGBA (uint8 NHWC) of the takes' frames at the bundle's
    camera: ``train_*`` from every ``every``-th frame outside the held-out range, ``val_*``
    from every ``every``-th of the validation take's first ``holdout`` frames."""
    from avatar_runtime.session.engine import Engine

    d = np.load(params)
    val_take = str(d["validation_take"])
    rows: dict[str, list[np.ndarray]] = {"train": [], "val": []}
    for take in d["takes"]:
        x = d[f"x.{take}"].astype(np.float32)
        split = np.zeros(len(x), bool)
        if str(take) == val_take:
            split[:holdout] = True
        idx = np.arange(len(x))[::every]
        rows["train"].append(x[idx[~split[idx]]])
        rows["val"].append(x[idx[split[idx]]])
    out: dict[str, np.ndarray] = {}
    with Engine(bundle, "cpu") as engine:
        for part, chunks in rows.items():
            x = np.concatenate(chunks)
            raster = np.concatenate([engine.prepare(x[i:i + 8]) for i in range(0, len(x), 8)])
            target = np.concatenate([engine.refine(raster[i:i + 8])
                                     for i in range(0, len(raster), 8)])
            out[f"{part}_raster"], out[f"{part}_target"] = raster, target
        plate = engine.bundle.path_of(next(iter(engine.manifest.backgrounds.values())))
        size = engine.size[0]
    from PIL import Image

    out["plate"] = np.asarray(Image.open(plate).convert("RGB").resize((size, size)))
    return out


def _tensor(u8: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.array(u8, copy=True)).permute(0, 3, 1, 2).float() / 255.0


def _premultiplied(x: torch.Tensor) -> torch.Tensor:
    return torch.cat([x[:, :3] * x[:, 3:], x[:, 3:]], dim=1)


def distill(data: dict[str, np.ndarray], out: str | Path, *, steps: int = 3000, batch: int = 8,
            lr: float = 1e-3, net: RendererNetConfig = LIGHT_NET, seed: int = 0,
            log_every: int = 100, checkpoint_every: int = 250,
            report: Callable[[str], None] = lambda _line: None) -> NeuralRenderer:
    """Train (or resume) the student in ``out``; returns it in eval mode. ``report`` gets a
    progress line every ``log_every`` steps."""
    out = Path(out)
    torch.manual_seed(seed)
    model = NeuralRenderer(**to_dict(net))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    step = 0
    try:
        weights, meta, state = load_checkpoint(out, CHECKPOINT, train_state=True)
        model.load_state_dict({k[4:]: v.float() for k, v in weights.items()})
        assert state is not None
        opt.load_state_dict(state["optimizers"]["g"])
        step = int(meta["step"])
        report(f"resumed at step {step}")
    except CheckpointError:
        pass
    rng = np.random.default_rng(seed + step)
    xs, ys = data["train_raster"], data["train_target"]
    t0 = time.perf_counter()
    model.train()
    while step < steps:
        # cosine decay to 5 % of lr
        for g in opt.param_groups:
            g["lr"] = lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * step / steps)))
        idx = rng.integers(len(xs), size=batch)
        x, y = _tensor(xs[idx]), _premultiplied(_tensor(ys[idx]))
        pred = _premultiplied(rgba(model(x)))
        loss = F.l1_loss(pred, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if step % log_every == 0:
            report(f"step {step} loss {loss.item():.5f} {time.perf_counter() - t0:.0f} s")
        if step % checkpoint_every == 0 or step == steps:
            save_checkpoint(out, CHECKPOINT, {f"net.{k}": v for k, v in model.state_dict().items()},
                            {"model": "NeuralRenderer", "step": step},
                            train_state={"optimizers": {"g": opt.state_dict()}})
    return model.eval()


@torch.no_grad()
def evaluate(model: NeuralRenderer, data: dict[str, np.ndarray]) -> dict[str, float]:
    """PSNR of the student's RGBA laid over the plate against the full tier's, on the held-out
    frames, and the matte's mean absolute difference."""
    plate = _tensor(data["plate"][None])[:, :3] if "plate" in data else 0.5
    psnr, matte = [], []
    for i in range(0, len(data["val_raster"]), 16):
        x = _tensor(data["val_raster"][i:i + 16])
        ref = _tensor(data["val_target"][i:i + 16])
        got = torch.cat([rgba(model(x))[:, :3].mul(255).round().div(255), rgba(model(x))[:, 3:]],
                        1)
        comp = lambda t: t[:, :3] * t[:, 3:] + plate * (1 - t[:, 3:])  # noqa: E731
        mse = (comp(got) - comp(ref)).square().mean(dim=(1, 2, 3)).clamp_min(1e-10)
        psnr += [10 * math.log10(1 / float(e)) for e in mse]
        matte += (got[:, 3] - ref[:, 3]).abs().mean(dim=(1, 2)).tolist()
    return {"psnr_vs_full_db": float(np.mean(psnr)), "matte_mae_vs_full": float(np.mean(matte)),
            "frames": len(psnr)}


def save_artifact(model: NeuralRenderer, out: str | Path, metrics: dict[str, Any],
                  net: RendererNetConfig = LIGHT_NET, *, data_hash: str = "unknown") -> Path:
    """The fp16 ``renderer`` checkpoint that ``training.train_renderer.load_renderer`` reads."""
    config = replace(RendererTrainConfig(), net=net)
    size = 256
    meta = {"model": "NeuralRenderer", "config": to_dict(config), "size": size,
            "parameters": parameter_count(model),
            "gflop_per_frame": renderer_flops(model, size) / 1e9, "evaluation": metrics,
            "perceptual": "distilled from the full tier (L1 on premultiplied RGBA)",
            "data_hash": data_hash}
    return save_checkpoint(out, "renderer", {f"net.{k}": v for k, v in model.state_dict().items()},
                           meta, dtype=torch.float16)
