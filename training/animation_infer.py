"""Torch inference with a trained animation model: what evaluation, the style presets and the
style map run (the runtime runs the same computation on ONNX, ``avatar_runtime/animation``).

* ``load_animation_models``: the five models of a run's last stage, or of ``artifacts/animation``
  (fp16 weights load into fp32 models);
* ``style_of``: the style encoder's mean z_style of parameter windows;
* ``animate``: visemes + z_style -> (T, 518) parameters ``[x_mouth | x_eyes | x_pose]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from training.checkpoints import CheckpointError, has_checkpoint, load_checkpoint
from training.configs import AnimationTrainConfig, config_from_dict
from training.models.animation_net import AnimationNet
from training.models.sequence_vae import SequenceVAE
from training.models.style_encoder import StyleEncoder
from training.models.style_vae_2d import StyleVAE2D

MODEL_NAMES = ("eyes_prior", "pose_prior", "style_encoder", "animation_net", "style_vae_2d")


def models_for(config: AnimationTrainConfig) -> dict[str, nn.Module]:
    """Untrained models of ``config``'s architecture (statistics buffers at 0 / 1)."""
    from training.face_params import POSE, Z_EYES

    return {
        "eyes_prior": SequenceVAE(config.eyes_prior, Z_EYES.stop - Z_EYES.start),
        "pose_prior": SequenceVAE(config.pose_prior, POSE.stop - POSE.start),
        "style_encoder": StyleEncoder(config.style),
        "animation_net": AnimationNet(config.anim),
        "style_vae_2d": StyleVAE2D(config.style2d),
    }


def load_weights(models: dict[str, nn.Module], weights: dict[str, torch.Tensor]) -> None:
    """Load ``{"<model>.<param>": tensor}`` into ``models`` (fp16 artifacts into fp32)."""
    for name, model in models.items():
        prefix = f"{name}."
        model.load_state_dict({k[len(prefix):]: v.float() if v.is_floating_point() else v
                               for k, v in weights.items() if k.startswith(prefix)})


def load_animation_models(
    directory: str | Path, name: str | None = None
) -> tuple[dict[str, nn.Module], dict[str, Any]]:
    """(models in eval mode, meta) from checkpoint ``name`` in ``directory``; by default the
    run's last finished stage (``style2d``, or ``animation`` for a no-style run), or the
    artifact ``animation``. A checkpoint whose meta lists ``models`` holds (and returns) only
    those."""
    directory = Path(directory)
    if name is None:
        name = next((n for n in ("style2d", "animation", "no_style")
                     if has_checkpoint(directory, n)), None)
        if name is None:
            raise CheckpointError(f"{directory} holds no animation checkpoint")
    weights, meta, _ = load_checkpoint(directory, name)
    if meta.get("model") != "animation":
        raise CheckpointError(f"{directory / name} is not an animation-model checkpoint")
    models = models_for(config_from_dict(AnimationTrainConfig, meta["config"]))
    models = {k: v for k, v in models.items() if k in meta.get("models", MODEL_NAMES)}
    load_weights(models, weights)
    for model in models.values():
        model.eval()
    return models, meta


@torch.no_grad()
def style_of(models: dict[str, nn.Module], windows: list[np.ndarray]) -> np.ndarray:
    """(N, 128) encoder means of parameter windows, each (T_i, 518) (any lengths)."""
    enc = models["style_encoder"]
    return np.stack([enc(torch.from_numpy(np.asarray(w, np.float32))[None])[0][0].numpy()
                     for w in windows])


@torch.no_grad()
def animate(models: dict[str, nn.Module], visemes: np.ndarray, z_style: np.ndarray) -> np.ndarray:
    """(T, 518) parameters for ``visemes`` (T,) spoken in style ``z_style`` (128,)."""
    vis = torch.from_numpy(np.array(visemes, np.int64))[None]
    z = torch.from_numpy(np.asarray(z_style, np.float32))[None]
    t = vis.shape[1]
    x_mouth, z_eyes, z_pose = models["animation_net"](vis, z)
    x_eyes = models["eyes_prior"].decode(z_eyes, t)
    x_pose = models["pose_prior"].decode(z_pose, t)
    return torch.cat([x_mouth, x_eyes, x_pose], dim=2)[0].numpy()


@torch.no_grad()
def style_to_2d(models: dict[str, nn.Module], z_style: np.ndarray) -> np.ndarray:
    """(N, 2) means of the 2D style VAE's encoder for z_style (N, 128)."""
    mu, _ = models["style_vae_2d"].encode(torch.from_numpy(np.asarray(z_style, np.float32)))
    return mu.numpy()


@torch.no_grad()
def style_from_2d(models: dict[str, nn.Module], points: np.ndarray) -> np.ndarray:
    """(N, 128) z_style decoded from 2D points (N, 2)."""
    return models["style_vae_2d"].decode(torch.from_numpy(np.asarray(points, np.float32))).numpy()
