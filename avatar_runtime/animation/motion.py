"""``MotionBank``: replayed eye and head motion that keeps the face alive, in the current style.

The animation net predicts the expected eye and pose latents for the visemes and the style; the
unpredictable part (blinks, saccades, head drift) averages out of an MSE-trained net, so alone it
gives a face that never blinks in silence. The bank (built by ``training/motion_bank.py``) holds
the priors' latents of real training windows, each centred on its own mean, with the window's
z_style. ``latents`` chains the windows nearest to the session's style, from a random start,
crossfading one pose step at every join, and returns them on an utterance's padded grid; the
``Animator`` adds them to the net's ``Z_eyes`` / ``Z_pose`` before the prior decoders.
"""

from __future__ import annotations

import numpy as np

from avatar_runtime.animation.animator import Motion
from avatar_runtime.animation.chunks import ReceptiveFields
from avatar_runtime.errors import HeadModelError

FORMAT = "avatar-motion-bank/1"
NEAREST = 4
"""Windows the chain draws from: the ones whose z_style is nearest to the current style."""


class MotionBank:
    """The bank's windows (see the module docstring).

    Args:
        z_style: (N, 128) the style of each window.
        eyes: (N, Se, 128) centred Z_eyes of each window.
        pose: (N, Sp, 128) centred Z_pose of each window.
        fields: the animation models' pooling factors (frames per eye / pose step).

    Raises:
        HeadModelError: shapes that disagree with each other or with ``fields``.
    """

    def __init__(self, z_style: np.ndarray, eyes: np.ndarray, pose: np.ndarray,
                 fields: ReceptiveFields, *, path: str = "motion bank") -> None:
        fe, fp = fields.eyes_factor, fields.pose_factor
        n = len(z_style)
        ok = (z_style.ndim == 2 and z_style.shape[1] == 128 and n >= 1
              and eyes.shape[0] == pose.shape[0] == n and eyes.shape[2] == pose.shape[2] == 128
              and eyes.shape[1] * fe == pose.shape[1] * fp and pose.shape[1] >= 3)
        if not ok:
            raise HeadModelError(f"{path} has inconsistent shapes: z_style {z_style.shape}, eyes "
                                 f"{eyes.shape}, pose {pose.shape} (at {fe} and {fp} frames per "
                                 "step, at least 3 pose steps)", path)
        for name, a in (("z_style", z_style), ("eyes", eyes), ("pose", pose)):
            if not np.isfinite(a).all():
                raise HeadModelError(f"{path}: {name} holds non-finite values", path)
        self.z_style = z_style.astype(np.float32)
        self.eyes, self.pose = eyes.astype(np.float32), pose.astype(np.float32)
        self.fields = fields
        self.window_frames = pose.shape[1] * fp

    @classmethod
    def load(cls, path, fields: ReceptiveFields) -> MotionBank:
        """Read a bank npz (plain arrays only; never unpickles).

        Raises:
            HeadModelError: not a bank of this format, or bad shapes.
        """
        try:
            with np.load(path, allow_pickle=False) as f:
                if str(f["format"]) != FORMAT:
                    raise HeadModelError(f"{path} is not an {FORMAT} file", str(path))
                return cls(f["z_style"], f["eyes"], f["pose"], fields, path=str(path))
        except (OSError, KeyError, ValueError) as exc:
            raise HeadModelError(f"{path} is not a readable motion bank: {exc}", str(path)) from exc

    def nearest(self, z_style: np.ndarray) -> np.ndarray:
        """Indices of the ``NEAREST`` windows closest to ``z_style``, nearest first."""
        d = np.linalg.norm(self.z_style - np.asarray(z_style, np.float32)[None], axis=1)
        return np.argsort(d, kind="stable")[:NEAREST]

    def latents(self, z_style: np.ndarray, frames: int, rng: np.random.Generator) -> Motion:
        """Motion latents for an utterance of ``frames`` frames (``Animator`` grid)."""
        fe, fp = self.fields.eyes_factor, self.fields.pose_factor
        steps = self.fields.padded_length(frames) // fp  # pose steps needed
        ratio = fp // fe
        pool = self.nearest(z_style)
        w = int(rng.choice(pool))
        start = int(rng.integers(0, self.pose.shape[1] - 1))
        pose, eyes = [self.pose[w, start:]], [self.eyes[w, start * ratio:]]
        have = len(pose[0])
        while have < steps:
            w = int(rng.choice(pool))
            # One pose step (and its eye steps) shared by both windows, at equal weight.
            pose[-1] = pose[-1].copy()
            pose[-1][-1] = 0.5 * (pose[-1][-1] + self.pose[w, 0])
            eyes[-1] = eyes[-1].copy()
            ramp = np.linspace(0.0, 1.0, ratio, dtype=np.float32)[:, None]
            eyes[-1][-ratio:] = (1 - ramp) * eyes[-1][-ratio:] + ramp * self.eyes[w, :ratio]
            pose.append(self.pose[w, 1:])
            eyes.append(self.eyes[w, ratio:])
            have += len(pose[-1])
        return (np.concatenate(eyes)[: steps * ratio], np.concatenate(pose)[:steps])
