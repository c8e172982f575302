"""Style presets found without labels: k-means on the z_style of training windows.

The style encoder maps every few seconds of performance to a z_style; windows spoken in the
same way land together. ``find_presets`` clusters the encoder means of overlapping windows of
the training frames and keeps each cluster's centre as a preset vector, with its point in the
2D style space. Clusters are numbered here; a person (or the evaluator, who may look at the
hidden labels) names them after looking at them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from torch import nn

from training.animation_infer import style_of, style_to_2d
from training.data.param_sequences import split_segments
from training.face_params import FaceParams

PRESET_WINDOW = 100
"""Frames per window (4 s)."""
PRESET_STRIDE = 25


@dataclass(frozen=True)
class Presets:
    """``k`` cluster centres and the training windows they came from."""

    z_style: np.ndarray
    """(k, 128) cluster centres."""
    point_2d: np.ndarray
    """(k, 2) the centres in the 2D style space."""
    spans: list[tuple[str, int, int]]
    """(take, start, stop) of every clustered window."""
    assign: np.ndarray
    """(N,) the cluster of each window."""


def training_windows(params: FaceParams) -> list[tuple[str, int, int]]:
    """(take, start, stop) of overlapping windows of the training frames."""
    train, _ = split_segments(params)
    return [(s.take, s.start + a, s.start + a + PRESET_WINDOW) for s in train
            for a in range(0, len(s.x) - PRESET_WINDOW + 1, PRESET_STRIDE)]


PRESETS_K = 6
"""Clusters: more than the actor's four styles, because windows straddle style changes and
intensities ramp; with k = 4 the neutral and angry windows share one cluster (we looked:
docs/animation.md)."""


def find_presets(models: dict[str, nn.Module], params: FaceParams, k: int = PRESETS_K,
                 seed: int = 0) -> Presets:
    """Cluster the training windows' z_style into ``k`` presets (k-means, 20 restarts)."""
    from sklearn.cluster import KMeans

    spans = training_windows(params)
    z = style_of(models, [params.x[t][a:b] for t, a, b in spans])
    km = KMeans(n_clusters=k, n_init=20, random_state=seed).fit(z)
    centres = km.cluster_centers_.astype(np.float32)
    return Presets(centres, style_to_2d(models, centres), spans, km.labels_)
