"""The animation model's training data: random windows of the per-frame 518-d parameters and
their viseme IDs (paper Sec. 4.3: sequences of 2.5 to 10 s), from the face artifacts'
``params.npz`` alone (``training/face_params.py``), so no capture dataset is needed.

The validation frames (take 3, the first 500) are never drawn for training.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from training.face_params import FaceParams


@dataclass(frozen=True)
class Segment:
    """One contiguous run of frames: ``x`` (T, 518) float32, ``visemes`` (T,) int64."""

    take: str
    start: int
    x: np.ndarray
    visemes: np.ndarray


def split_segments(params: FaceParams) -> tuple[list[Segment], list[Segment]]:
    """``(train, validation)`` runs of frames: the validation range, and everything else."""
    v_take, v_frames = params.validation
    train, val = [], []
    for take, x in params.x.items():
        vis = params.visemes[take]
        if take == v_take:
            val.append(Segment(take, 0, x[:v_frames], vis[:v_frames]))
            if v_frames < len(x):
                train.append(Segment(take, v_frames, x[v_frames:], vis[v_frames:]))
        else:
            train.append(Segment(take, 0, x, vis))
    return train, val


class SequenceSampler:
    """Draws batches of equal-length windows from segments, with a seeded torch generator.

    Args:
        segments: where to draw from.
        fps: frames per second (for the lengths in seconds).
        min_s, max_s: the range of window lengths; each batch draws one length.
    """

    def __init__(self, segments: list[Segment], fps: int, min_s: float, max_s: float) -> None:
        if not segments:
            raise ValueError("no segments to draw training sequences from")
        self.segments, self.fps = segments, fps
        self.longest = max(len(s.x) for s in segments)
        self.min_frames = max(1, min(round(min_s * fps), self.longest))
        self.max_frames = max(self.min_frames, min(round(max_s * fps), self.longest))

    def length(self, gen: torch.Generator) -> int:
        """A window length in frames, uniform in [min, max]."""
        span = self.max_frames - self.min_frames + 1
        return self.min_frames + int(torch.randint(span, (1,), generator=gen))

    def batch(
        self, batch: int, length: int, gen: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(x (B, L, 518) float32, visemes (B, L) int64): windows drawn uniformly over every
        frame position at which a window of ``length`` fits."""
        fits = [s for s in self.segments if len(s.x) >= length]
        if not fits:
            raise ValueError(f"no segment holds {length} frames (longest {self.longest})")
        counts = torch.tensor([len(s.x) - length + 1 for s in fits], dtype=torch.float64)
        which = torch.multinomial(counts, batch, replacement=True, generator=gen)
        xs, vs = [], []
        for i in which.tolist():
            seg = fits[i]
            start = int(torch.randint(len(seg.x) - length + 1, (1,), generator=gen))
            xs.append(seg.x[start:start + length])
            vs.append(seg.visemes[start:start + length])
        return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(vs))
