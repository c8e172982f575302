"""Which inputs a chunk of animation frames needs: the receptive fields and the pooling grid.

The animation net is non-causal (convolutions look both ways in time) but each output depends
on a bounded stretch of input, so frames ``[t0, t1)`` of an utterance can be computed from a
window of visemes around them and come out equal to the whole-utterance result. Three things set
the window (all in 25 fps frames):

* ``receptive_field`` (R): the net's conv stack sees ``R`` frames each side of a frame
  (layers x kernel // 2; 24 for the cpu preset).
* the priors' pooling grid: Z_eyes has one step per ``eyes_factor`` frames (4) and Z_pose one
  per ``pose_factor`` (16), each step the average of an aligned block of frames. The window
  therefore starts on a multiple of ``pose_factor`` and spans a multiple of it.
* the prior decoders' context: a decoded frame depends on ``eyes_context`` / ``pose_context``
  latent steps each side.

An utterance of T frames is padded at the end to ``Tp`` (the next multiple of ``pose_factor``)
by repeating its last viseme, exactly as the whole-sequence model does; outputs past T are
dropped. Convolutions zero-pad at the utterance's ends, so a window may stop short of its
context only where it touches them, which is where the whole-sequence run stops too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from avatar_runtime.errors import ParameterError


@dataclass(frozen=True)
class ReceptiveFields:
    """The numbers the exporter writes into the ONNX metadata (``exporters/animation.py``)."""

    receptive_field: int
    """R: frames each side one conv feature frame of the animation net depends on."""
    eyes_factor: int = 4
    """Frames per Z_eyes step."""
    pose_factor: int = 16
    """Frames per Z_pose step; also the length the animation net's input must be a multiple of."""
    eyes_context: int = 3
    """Z_eyes steps each side a decoded eye frame depends on."""
    pose_context: int = 3
    """Z_pose steps each side a decoded pose frame depends on."""
    head_reach: int = 1
    """Pooled steps each side the latent heads' convolution reads (kernel 3: 1)."""

    def __post_init__(self) -> None:
        if min(self.receptive_field, self.eyes_context, self.pose_context, self.head_reach) < 0:
            raise ValueError(f"receptive fields must be >= 0: {self}")
        if self.eyes_factor < 1 or self.pose_factor % self.eyes_factor:
            raise ValueError(f"pose_factor must be a multiple of eyes_factor >= 1: {self}")

    def padded_length(self, frames: int) -> int:
        """Tp: ``frames`` rounded up to the pooling grid."""
        return math.ceil(frames / self.pose_factor) * self.pose_factor


@dataclass(frozen=True)
class ChunkPlan:
    """Where frames ``[t0, t1)`` of a T-frame utterance come from.

    ``window`` is the viseme range ``[a, b)`` of the padded utterance to run the animation net
    on (``a`` and ``b - a`` multiples of ``pose_factor``); ``eyes`` and ``pose`` are the latent
    ranges ``[j0, j1)`` (absolute step indices) to run each prior decoder on.
    """

    t0: int
    t1: int
    window: tuple[int, int]
    eyes: tuple[int, int]
    pose: tuple[int, int]


def plan_chunk(t0: int, t1: int, frames: int, fields: ReceptiveFields) -> ChunkPlan:
    """The inputs frames ``[t0, t1)`` of a ``frames``-long utterance need (see module doc)."""
    if frames < 1:
        raise ParameterError(f"an utterance needs at least one frame, got {frames}")
    if not 0 <= t0 < t1 <= frames:
        raise ParameterError(f"chunk [{t0}, {t1}) is not a non-empty range inside [0, {frames})")
    f = fields
    tp = f.padded_length(frames)

    def latents(factor: int, context: int) -> tuple[int, int]:
        return max(0, t0 // factor - context), min(tp // factor, -(-t1 // factor) + context)

    eyes = latents(f.eyes_factor, f.eyes_context)
    pose = latents(f.pose_factor, f.pose_context)
    # Feature frames that must be exact: the chunk's own (X_mouth) and those pooled into the
    # latent steps the decoders read, with the heads' reach around them.
    lo = min(t0, f.eyes_factor * (eyes[0] - f.head_reach), f.pose_factor * (pose[0] - f.head_reach))
    hi = max(t1, f.eyes_factor * (eyes[1] + f.head_reach), f.pose_factor * (pose[1] + f.head_reach))
    a = max(0, (lo - f.receptive_field) // f.pose_factor * f.pose_factor)
    b = min(tp, -(-(hi + f.receptive_field) // f.pose_factor) * f.pose_factor)
    return ChunkPlan(t0, t1, (a, b), eyes, pose)


def chunk_ranges(frames: int, chunk: int) -> list[tuple[int, int]]:
    """``[0, frames)`` cut into consecutive ranges of ``chunk`` frames (the last may be shorter)."""
    if chunk < 1:
        raise ParameterError(f"chunk must be at least 1 frame, got {chunk}")
    return [(s, min(s + chunk, frames)) for s in range(0, frames, chunk)]
