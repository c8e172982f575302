"""Turn neural-renderer runs into the committed artifacts (``artifacts/renderer/``).

``write_renderer_artifacts(data, pairs, run, ablations, out)`` evaluates the main run and the
ablation runs on both held-out sets (``training/evaluate/render_eval.py``) and writes:

* ``renderer.safetensors`` + ``.json``: the main run's network (no discriminator), fp16 when the
  fp16-rounded network moves no RGBA value by more than half a uint8 step on validation frames
  (else fp32; the meta says which and the measured error), with the run's meta and the scores;
* ``scores.md`` and ``eval.json``: the table and the figures behind it.

With ``docs``: ``fig4.jpg`` (beta, F, I_orig, I_out, captured), ``ablation_mattes.jpg`` (the
mattes of every run beside the true mask) and the loss curves.
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from training.checkpoints import save_checkpoint
from training.configs import RendererTrainConfig, config_from_dict
from training.data.dataset import CaptureDataset
from training.data.render_pairs import RenderPairs, heldout_view
from training.evaluate.render_eval import evaluate_set, figure_rows, matte_figure, scores_table
from training.models.renderer_unet import parameter_count, renderer_flops
from training.train_renderer import load_renderer, split_pairs, to_tensor

FP16_TOLERANCE = 0.5 / 255.0
LABELS = {"raster": "raw raster + binary mask", "ours": "ours (alpha/beta/gamma + E_pri, E_bin)",
          "no-mask-reg": "ablation: no E_pri, E_bin", "direct": "ablation: no beta weighting"}


def validation_loader(val: RenderPairs):
    """``render_eval``'s loader of validation pairs: I_orig, captured, plates and true masks."""

    def load_val(rows):
        iorig, frames, plates = val.get(rows)
        return iorig, frames, plates, val.true_masks(rows)

    return load_val


def _loaders(val: RenderPairs, held: dict[str, np.ndarray]):
    load_val = validation_loader(val)

    def load_held(rows):
        plates = np.broadcast_to(held["plate"], (len(rows), *held["plate"].shape))
        return (np.asarray(held["iorig"][rows]), np.asarray(held["frames"][rows]), plates,
                np.asarray(held["masks"][rows]))

    return load_val, load_held


@torch.no_grad()
def fp16_error(model, iorig: np.ndarray) -> float:
    """Largest |rgba(fp16-rounded weights) - rgba(fp32)| over the frames ``iorig``."""
    from training.models.renderer_unet import rgba

    half = copy.deepcopy(model)
    for p in half.parameters():
        p.copy_(p.half().float())
    x = to_tensor(iorig)
    return float((rgba(model(x)) - rgba(half(x))).abs().max())


def write_renderer_artifacts(data: str | Path, pairs: str | Path, run: str | Path,
                             ablations: dict[str, str | Path], out: str | Path, *,
                             docs: str | Path | None = None) -> dict[str, Any]:
    """Evaluate and write the artifacts; returns the evaluation document."""
    ds, out = CaptureDataset(data), Path(out)
    model, meta = load_renderer(run)
    models = {"ours": model}
    metas = {"ours": meta}
    for name, path in ablations.items():
        models[name], metas[name] = load_renderer(path)
    config = config_from_dict(RendererTrainConfig, meta["config"])
    _, val = split_pairs(pairs, ds, config)
    held = heldout_view(pairs)
    load_val, load_held = _loaders(val, held)
    results = {"held-out frames": evaluate_set(models, load_val, len(val)),
               "held-out camera": evaluate_set(models, load_held, len(held["iorig"]))}
    rows = np.linspace(0, len(val) - 1, 32).round().astype(int)
    err16 = fp16_error(model, val.get(rows)[0])
    dtype = torch.float16 if err16 <= FP16_TOLERANCE else None
    doc = {
        "results": results, "labels": LABELS, "fp16_max_abs_error": err16,
        "weights_dtype": "float16" if dtype else "float32",
        "runs": {name: {"steps": m["step"], "train_s": m["train_s"], "config": m["config"],
                        "perceptual": m["perceptual"]} for name, m in metas.items()},
    }  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    weights = {f"net.{k}": v for k, v in model.state_dict().items()}
    keep = {k: v for k, v in meta.items() if k not in ("history", "val_history")}
    keep["weights_dtype"], keep["fp16_max_abs_error"] = doc["weights_dtype"], err16
    keep["parameters"] = parameter_count(model)
    keep["gflop_per_frame"] = {str(s): renderer_flops(model, s) / 1e9 for s in (256, 512)}
    save_checkpoint(out, "renderer", weights, {**keep, "eval": doc}, dtype=dtype)
    (out / "eval.json").write_text(json.dumps(doc, indent=1))
    (out / "scores.md").write_text(scores_table(results, LABELS))
    if docs:
        _figures(Path(docs), models, ds, val, held, Path(run), ablations)
    return doc


def _figures(docs: Path, models, ds, val: RenderPairs, held, run: Path, ablations) -> None:
    docs.mkdir(parents=True, exist_ok=True)
    picks = []
    for cam in ds.cameras:  # the middle validation frame of every training camera
        rows = [i for i in range(len(val)) if val.sources[val.locate(i)[0]][4] == cam]
        if rows:
            picks.append((f"{cam}, held-out frame", rows[len(rows) // 2]))
    samples, mattes = [], []
    for label, i in picks:
        iorig, frames, plates = val.get([i])
        samples.append((label, iorig[0], frames[0], plates[0]))
        mattes.append((label, iorig[0], None, val.true_masks([i])[0]))
    j = len(held["iorig"]) // 2
    samples.append(("held-out camera", np.asarray(held["iorig"][j]),
                    np.asarray(held["frames"][j]), held["plate"]))
    mattes.append(("held-out camera", np.asarray(held["iorig"][j]), None,
                   np.asarray(held["masks"][j])))
    figure_rows(models["ours"], samples).save(docs / "fig4.jpg", quality=90)
    matte_figure(models, LABELS, mattes).save(docs / "ablation_mattes.jpg", quality=90)
    for src, name in [(run, "ours"), *((Path(p), n) for n, p in ablations.items())]:
        for pic in ("losses", "validation"):
            if (src / f"{pic}.png").is_file():
                shutil.copyfile(src / f"{pic}.png", docs / f"{pic}_{name}.png")
