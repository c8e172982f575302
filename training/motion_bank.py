"""The motion bank: real eye and head motion of the training performances in the priors' latent
space, which the runtime replays on top of the animation net so that the head stays alive.

Why: the animation net is trained with an MSE, so it predicts the *expected* Z_eyes and Z_pose
for a viseme sequence and a style. Blinks, saccades and small head drifts are not predictable
from visemes, so their expectation is flat: on silence the net's eyes never blink and its head
never moves (``benchmarks/eval_idle.py``: 0.0 % blink frames and a rotation std of 0.0000 rad,
against 3.5 % and 0.032 rad in the captured takes). Sampling N(0, I) in the priors' latent space
does not help either (we tried: no blink in 1600 frames; the KL weight is 1e-4, so the posterior
is far from the unit Gaussian, and blinks are rare, large events, not Gaussian noise).

So the bank keeps the priors' posterior means of real training windows, each centred on its own
mean over time (what is left is the motion, not the pose or gaze the style sets), with the
window's z_style. At run time the session adds a chain of the windows nearest to the current
style to the net's latents before the prior decoders (``avatar_runtime/animation/motion.py``);
decoded, idle blinks on 1.8-4.7 % of frames depending on the style, with a rotation std of
0.021-0.025 rad (docs/runtime.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from training.animation_infer import style_of
from training.data.param_sequences import split_segments
from training.face_params import POSE, Z_EYES, FaceParams

BANK_WINDOW = 256
"""Frames per bank window (10.24 s); a multiple of the pose prior's 16 frames per step."""
BANK_STRIDE = 128
"""Frames between window starts (windows overlap by half)."""
FORMAT = "avatar-motion-bank/1"


def longest_window(models: dict[str, nn.Module], params: FaceParams) -> int:
    """``BANK_WINDOW``, or where no training segment is that long (a short capture), the
    longest segment's length on the priors' step grid."""
    from math import lcm

    step = lcm(models["pose_prior"].factor, models["eyes_prior"].factor)
    longest = max(len(s.x) for s in split_segments(params)[0])
    return min(BANK_WINDOW, longest // step * step)


@torch.no_grad()
def build_motion_bank(models: dict[str, nn.Module], params: FaceParams, *,
                      window: int = BANK_WINDOW,
                      stride: int = BANK_STRIDE) -> dict[str, np.ndarray]:
    """The bank's arrays from the training frames of ``params`` (the validation range is left out).

    Returns:
        ``{"format", "z_style" (N, 128), "eyes" (N, window / 4, 128), "pose" (N, window / 16,
        128), "frames_per_window"}``; latents are float16, centred per window.

    Raises:
        ValueError: no training segment is as long as one window, or ``window`` is off the
            priors' step grid.
    """
    eyes_prior, pose_prior = models["eyes_prior"], models["pose_prior"]
    if window % pose_prior.factor or window % eyes_prior.factor:
        raise ValueError(f"a bank window of {window} frames is off the priors' step grid "
                         f"({eyes_prior.factor} and {pose_prior.factor} frames per step)")
    train, _ = split_segments(params)
    spans = [(s, a) for s in train for a in range(0, len(s.x) - window + 1, stride)]
    if not spans:
        raise ValueError(f"no training segment holds a {window}-frame window")
    styles, eyes, pose = [], [], []
    for segment, a in spans:
        x = np.ascontiguousarray(segment.x[a : a + window], np.float32)
        styles.append(style_of(models, [x])[0])
        for prior, part, out in ((eyes_prior, Z_EYES, eyes), (pose_prior, POSE, pose)):
            mu, _ = prior.encode(torch.from_numpy(x[:, part])[None])
            mu = mu[0].numpy()
            out.append(mu - mu.mean(axis=0, keepdims=True))
    return {
        "format": np.array(FORMAT),
        "frames_per_window": np.array(window),
        "z_style": np.stack(styles).astype(np.float32),
        "eyes": np.stack(eyes).astype(np.float16),
        "pose": np.stack(pose).astype(np.float16),
    }


def write_motion_bank(path: str | Path, bank: dict[str, np.ndarray]) -> Path:
    """Store ``bank`` as a compressed npz (plain arrays, loadable with ``allow_pickle=False``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **bank)
    return path
