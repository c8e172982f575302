"""Turn animation-model runs into the committed artifacts the runtime and the bundle build on.

``write_animation_artifacts(run, ablation, data, out, docs)`` writes into ``out``
(``artifacts/animation/`` for the default avatar):

* ``animation.safetensors`` + ``.json``: the five models (both priors, style encoder, animation
  net, 2D style VAE) of the run, fp16 when the fp16-rounded models move no output parameter by
  more than ``FP16_TOLERANCE`` standard deviations on the validation windows, else fp32; the
  meta holds the config, the final training losses and the evaluation;
* ``no_style.safetensors`` + ``.json``: the ablation's animation net alone (its priors are the
  main run's, checked equal), so the evaluation can be rerun from the artifacts;
* ``presets.json``: the style presets (``style_presets.py``), named by the evaluator and
  pushed from neutral by their cycle-consistent gains (``apply_strength``);
* ``style_map.jpg``: the style map (``style_map.py``), also copied to ``docs``;
* ``scores.md`` / ``eval.json``: the evaluation (``training/evaluate/animation_eval.py``).

``docs`` also gets the 2D style-space scatter and the loss curves.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from training.animation_infer import animate, load_animation_models, style_of, style_to_2d
from training.checkpoints import save_checkpoint
from training.data.param_sequences import split_segments
from training.evaluate.animation_eval import (
    LipGeometry,
    evaluate_animation,
    format_table,
    majority_labels,
    name_clusters,
    style_windows,
)
from training.evaluate.face_eval import half_rounded
from training.evaluate.style_pictures import plot_style_space
from training.face_params import FaceParams, load_params, merge_params
from training.style_map import save_style_map, style_map_over
from training.style_presets import apply_strength, find_presets, script_visemes

FP16_TOLERANCE = 0.01
"""Largest change fp16 weights may make to any output parameter, in its standard deviations."""


def fp16_error(models: dict[str, nn.Module], params: FaceParams) -> float:
    """Largest |animate(fp16) - animate(fp32)| / std over the validation frames."""
    _, val = split_segments(params)
    half = {k: half_rounded(m) for k, m in models.items()}
    std = np.concatenate([s.x for s in split_segments(params)[0]]).std(0) + 1e-6
    worst = 0.0
    for seg in val:
        z = style_of(models, [seg.x])[0]
        a, b = animate(models, seg.visemes, z), animate(half, seg.visemes, z)
        worst = max(worst, float((np.abs(a - b) / std).max()))
    return worst


def _final_losses(run: Path, stages: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Stage -> the last logged value of each training and validation term."""
    out = {}
    for stage in stages:
        history = json.loads((run / f"{stage}.json").read_text())["history"]
        out[stage] = {k: v[-1] for k, v in history.items() if not k.endswith("step") and v}
    return out


def write_animation_artifacts(run: str | Path, ablation: str | Path, data: str | Path,
                              out: str | Path, *, docs: str | Path | None = None,
                              face: str | Path = "artifacts/face",
                              extra: str | Path | None = None) -> dict[str, Any]:
    """Evaluate the runs, write the artifacts (and pictures); returns the evaluation.

    ``extra`` is the ``avatar perform`` file the runs trained on besides the capture's
    parameters: its windows join the k-means of the presets (which are named from the capture's
    windows, the only ones with hidden labels); the evaluation uses the capture alone."""
    from training.head.build import build_head
    from training.train_face import load_face_model

    out, face = Path(out), Path(face)
    params = load_params(face / "params.npz")
    trained_on = params if extra is None else merge_params(params, load_params(extra))
    models, meta = load_animation_models(run)
    ablation_models, ab_meta = load_animation_models(ablation, "animation")
    for m in (meta, ab_meta):
        if m["data_hash"] != trained_on.data_hash:
            raise ValueError(f"a run was trained on other parameters than {face}/params.npz"
                             + ("" if extra is None else f" + {extra}"))
    for prior in ("eyes_prior", "pose_prior"):
        for k, v in models[prior].state_dict().items():
            if not torch.equal(v, ablation_models[prior].state_dict()[k]):
                raise ValueError(f"{ablation} has other priors than {run}; train the ablation "
                                 "from a copy of the run's priors checkpoint")
    head, atlas, _ = build_head()
    mouth, eyes = load_face_model(face, "mouth")[0], load_face_model(face, "eyes")[0]
    geometry = LipGeometry(head, mouth, eyes)

    err = fp16_error(models, params)
    half = err <= FP16_TOLERANCE
    shipped = {k: half_rounded(m) for k, m in models.items()} if half else models
    found = find_presets(shipped, trained_on)  # every training window, extra takes included
    _, styles = style_windows(data, params)
    named = [i for i, (take, _, _) in enumerate(found.spans) if take in params.x]  # capture's
    names = name_clusters(found.assign[named],
                          majority_labels(data, [found.spans[i] for i in named]), styles,
                          k=len(found.z_style))
    sizes = np.bincount(found.assign)
    presets = {name: {"z_style": [float(v) for v in found.z_style[i]],
                      "point_2d": [float(v) for v in found.point_2d[i]],
                      "description": f"k-means cluster {i} of {sizes[i]} training windows "
                                     f"(4 s); named {name} after its capture windows"}
               for i, name in enumerate(names)}
    presets = apply_strength(shipped, presets, script_visemes(trained_on))
    vectors = {n: np.array(p["z_style"], np.float32) for n, p in presets.items()}
    no_style = ablation_models["animation_net"]
    no_style = half_rounded(no_style) if half else no_style  # evaluated as it is stored
    ablation_shipped = {**shipped, "animation_net": no_style}
    result = evaluate_animation(data, params, shipped, ablation_shipped, geometry, vectors)
    result["fp16_max_error_std"] = err

    out.mkdir(parents=True, exist_ok=True)
    dtype = torch.float16 if half else None
    weights = {f"{n}.{k}": v for n, m in models.items() for k, v in m.state_dict().items()}
    keep = ("model", "config", "data_hash", "steps")
    save_checkpoint(out, "animation", weights, {
        **{k: meta[k] for k in keep if k in meta}, "models": list(models),
        "capture_data_hash": params.data_hash,
        "extra_performances": None if extra is None else {
            "file": Path(extra).name, "takes": {k: len(v) for k, v in
                                                load_params(extra).x.items()}},
        "final_losses": _final_losses(Path(run), ("priors", "animation", "style2d")),
        "weights_dtype": "float16" if half else "float32",
        "fp16_max_error_std": err, "eval": result}, dtype=dtype)
    save_checkpoint(out, "no_style", {f"animation_net.{k}": v for k, v in
                                      ablation_models["animation_net"].state_dict().items()},
                    {**{k: ab_meta[k] for k in keep if k in ab_meta}, "models": ["animation_net"],
                     "final_losses": _final_losses(Path(ablation), ("animation",))}, dtype=dtype)
    (out / "presets.json").write_text(json.dumps(presets, indent=2) + "\n")
    (out / "eval.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "scores.md").write_text(format_table(result) + "\n")

    windows, _ = style_windows(data, params)
    z = style_of(shipped, [params.x[w.take][w.start:w.stop] for w in windows])
    points = style_to_2d(shipped, z)
    image, _, _ = style_map_over(shipped, mouth, eyes, head, atlas, points,
                                 {n: np.array(p["point_2d"]) for n, p in presets.items()},
                                 cell=128, strip=3)
    save_style_map(image, out / "style_map.jpg")
    if docs is not None:
        docs = Path(docs)
        docs.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / "style_map.jpg", docs / "style_map.jpg")
        plot_style_space(points, np.array([w.label for w in windows]), styles,
                         {n: np.array(p["point_2d"]) for n, p in presets.items()},
                         docs / "style_space.png")
        for stage in ("priors", "animation", "style2d"):
            shutil.copyfile(Path(run) / f"losses_{stage}.png", docs / f"losses_{stage}.png")
        shutil.copyfile(Path(ablation) / "losses_animation.png",
                        docs / "losses_animation_no_style.png")
    return result
