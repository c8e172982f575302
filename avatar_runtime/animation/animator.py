"""``Animator``: viseme IDs + z_style -> per-frame animation parameters, whole or in chunks.

It runs three ONNX models of a bundle (no torch): the animation net (visemes, z_style ->
X_mouth, Z_eyes, Z_pose) and the eye and pose prior decoders (Z_eyes -> x_eyes, Z_pose ->
x_pose). A frame's parameters are the 518 values ``[x_mouth (256) | x_eyes (256) | x_pose (6)]``
that the face decoders and the rasterizer read (the layout of ``training/face_params.py``).

``frames(t0, t1)`` computes any range from just the inputs it needs (``chunks.plan_chunk``) and
equals ``whole()`` on that range to float rounding, so a stream can start after one chunk.
``motion`` (optional, every method) adds latents to Z_eyes / Z_pose before the prior decoders:
the replayed eye and head motion of ``motion.MotionBank``, identical whole or chunked.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from avatar_runtime.animation.chunks import ReceptiveFields, chunk_ranges, plan_chunk
from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.errors import OnnxModelError, ParameterError
from avatar_runtime.text.visemes import N_VISEMES

#: Sizes of the three parts of one frame's parameters.
MOUTH, EYES, POSE = 256, 256, 6

Motion = tuple[np.ndarray, np.ndarray]
"""Latents added to the net's ``Z_eyes`` (Tp / 4, 128) and ``Z_pose`` (Tp / 16, 128) before the
prior decoders (``motion.MotionBank``), on the utterance's padded grid of Tp frames."""


def fields_from_metadata(net: OnnxModel, eyes: OnnxModel, pose: OnnxModel) -> ReceptiveFields:
    """Read the receptive fields the exporter stored in the three models' metadata."""

    def read(model: OnnxModel, key: str) -> int:
        value = model.metadata.get(key)
        if value is None or not value.isdigit():
            raise OnnxModelError(
                f"{model.label} has no metadata {key!r}; re-export it with "
                "'python -m exporters animation'", path=model.label)
        return int(value)

    fields = ReceptiveFields(
        receptive_field=read(net, "receptive_field"),
        eyes_factor=read(eyes, "frames_per_step"), pose_factor=read(pose, "frames_per_step"),
        eyes_context=read(eyes, "context_steps"), pose_context=read(pose, "context_steps"),
        head_reach=read(net, "head_reach"))
    for key, model, want in (("eyes_factor", eyes, fields.eyes_factor),
                             ("pose_factor", pose, fields.pose_factor)):
        if read(net, key) != want:
            raise OnnxModelError(f"{net.label} pools by {read(net, key)} frames for {key} but "
                                 f"{model.label} decodes {want} per step", path=net.label)
    return fields


class Animator:
    """The animation net and both prior decoders of one bundle.

    Args:
        net: the ``animation_net`` model.
        eyes: the ``eyes_prior_decoder`` model.
        pose: the ``pose_prior_decoder`` model.
    """

    def __init__(self, net: OnnxModel, eyes: OnnxModel, pose: OnnxModel) -> None:
        self.net, self.eyes, self.pose = net, eyes, pose
        self.fields = fields_from_metadata(net, eyes, pose)

    @staticmethod
    def check_inputs(visemes: np.ndarray, z_style: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Validated copies: visemes (T,) int64 in [0, 15), z_style (128,) finite float32."""
        v = np.asarray(visemes)
        if v.ndim != 1 or v.size == 0 or not np.issubdtype(v.dtype, np.integer):
            raise ParameterError(f"visemes must be a non-empty 1-D integer array, got "
                                 f"{v.dtype} {v.shape}")
        if v.min() < 0 or v.max() >= N_VISEMES:
            raise ParameterError(f"viseme IDs must be in [0, {N_VISEMES}), got "
                                 f"{int(v.min())}..{int(v.max())}")
        z = np.asarray(z_style, dtype=np.float32)
        if z.shape != (128,) or not np.isfinite(z).all():
            raise ParameterError(f"z_style must be 128 finite values, got shape {z.shape}")
        return v.astype(np.int64), z

    def _padded(self, visemes: np.ndarray) -> np.ndarray:
        tp = self.fields.padded_length(len(visemes))
        return np.concatenate([visemes, np.full(tp - len(visemes), visemes[-1], np.int64)])

    def check_motion(self, frames: int, motion: Motion | None) -> Motion | None:
        """``motion`` checked against an utterance of ``frames`` frames (module ``Motion``)."""
        if motion is None:
            return None
        tp = self.fields.padded_length(frames)
        want = ((tp // self.fields.eyes_factor, 128), (tp // self.fields.pose_factor, 128))
        got = tuple(np.shape(m) for m in motion)
        if len(motion) != 2 or got != want:
            raise ParameterError(f"motion latents for {frames} frames must be shaped {want}, "
                                 f"got {got}")
        return (np.asarray(motion[0], np.float32), np.asarray(motion[1], np.float32))

    def whole(self, visemes: np.ndarray, z_style: np.ndarray,
              motion: Motion | None = None) -> np.ndarray:
        """(T, 518) parameters of the whole utterance in one pass of each model."""
        v, z = self.check_inputs(visemes, z_style)
        motion = self.check_motion(len(v), motion)
        out = self.net(visemes=self._padded(v)[None], z_style=z[None])
        z_eyes, z_pose = out["Z_eyes"], out["Z_pose"]
        if motion is not None:
            z_eyes, z_pose = z_eyes + motion[0][None], z_pose + motion[1][None]
        x_eyes = self.eyes(Z_eyes=z_eyes)["x_eyes"][0]
        x_pose = self.pose(Z_pose=z_pose)["x_pose"][0]
        t = len(v)
        return np.concatenate([out["x_mouth"][0, :t], x_eyes[:t], x_pose[:t]], axis=1)

    def frames(self, visemes: np.ndarray, z_style: np.ndarray, t0: int, t1: int,
               motion: Motion | None = None) -> np.ndarray:
        """(t1 - t0, 518) parameters of frames ``[t0, t1)``, from a window around them."""
        v, z = self.check_inputs(visemes, z_style)
        motion = self.check_motion(len(v), motion)
        return self._frames(self._padded(v), z, len(v), t0, t1, motion)

    def _frames(self, vp: np.ndarray, z: np.ndarray, t: int, t0: int, t1: int,
                motion: Motion | None = None) -> np.ndarray:
        f = self.fields
        plan = plan_chunk(t0, t1, t, f)
        a, b = plan.window
        out = self.net(visemes=vp[None, a:b], z_style=z[None])
        parts = [out["x_mouth"][0, t0 - a : t1 - a]]
        for k, (model, key, name, factor, (j0, j1)) in enumerate((
            (self.eyes, "Z_eyes", "x_eyes", f.eyes_factor, plan.eyes),
            (self.pose, "Z_pose", "x_pose", f.pose_factor, plan.pose),
        )):
            offset = a // factor
            latent = out[key][:, j0 - offset : j1 - offset]
            if motion is not None:
                latent = latent + motion[k][None, j0:j1]
            decoded = model(**{key: np.ascontiguousarray(latent)})[name][0]
            parts.append(decoded[t0 - j0 * factor : t1 - j0 * factor])
        return np.concatenate(parts, axis=1)

    def stream(
        self, visemes: np.ndarray, z_style: np.ndarray, chunk: int = 25,
        motion: Motion | None = None,
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(t0, params (n, 518))`` for consecutive chunks of ``chunk`` frames."""
        v, z = self.check_inputs(visemes, z_style)
        motion = self.check_motion(len(v), motion)
        vp = self._padded(v)
        for t0, t1 in chunk_ranges(len(v), chunk):
            yield t0, self._frames(vp, z, len(v), t0, t1, motion)
