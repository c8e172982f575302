"""Style presets found without labels: k-means on the z_style of training windows.

The style encoder maps every few seconds of performance to a z_style; windows spoken in the
same way land together. ``find_presets`` clusters the encoder means of overlapping windows of
the training frames and keeps each cluster's centre as a preset vector, with its point in the
2D style space. Clusters are numbered here; a person (or the evaluator, who may look at the
hidden labels) names them after looking at them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
    silhouettes: dict[int, float] = field(default_factory=dict)
    """k -> mean silhouette, where k was chosen by ``choose_k`` (else empty)."""


def training_windows(params: FaceParams) -> list[tuple[str, int, int]]:
    """(take, start, stop) of overlapping windows of the training frames."""
    train, _ = split_segments(params)
    return [(s.take, s.start + a, s.start + a + PRESET_WINDOW) for s in train
            for a in range(0, len(s.x) - PRESET_WINDOW + 1, PRESET_STRIDE)]


PRESETS_K = 6
"""Clusters: more than the actor's four styles, because windows straddle style changes and
intensities ramp; with k = 4 the neutral and angry windows share one cluster (we looked:
docs/animation.md)."""


def silhouettes(z: np.ndarray, ks: range, seed: int = 0) -> dict[int, float]:
    """Mean silhouette of k-means with each k of ``ks`` on the rows of ``z`` (k < len(z)):
    how much closer each window is to its own cluster than to the next one, -1 to 1."""
    from sklearn.cluster import KMeans
    from sklearn.metrics import silhouette_score

    out = {}
    for k in ks:
        if 2 <= k < len(z):
            labels = KMeans(n_clusters=k, n_init=20, random_state=seed).fit_predict(z)
            out[k] = float(silhouette_score(z, labels))
    return out


def choose_k(z: np.ndarray, k_max: int, seed: int = 0) -> tuple[int, dict[int, float]]:
    """The number of styles the windows ``z`` hold, by the best mean silhouette over
    k = 2 .. ``k_max`` (1 where there are too few windows to compare two); returns (k, the
    silhouettes)."""
    scores = silhouettes(z, range(2, k_max + 1), seed)
    return (max(scores, key=scores.get) if scores else 1), scores


def find_presets(models: dict[str, nn.Module], params: FaceParams, k: int | None = PRESETS_K,
                 seed: int = 0, k_max: int = PRESETS_K) -> Presets:
    """Cluster the training windows' z_style into ``k`` presets (k-means, 20 restarts); with
    ``k`` None, into as many as ``choose_k`` finds (at most ``k_max``)."""
    from sklearn.cluster import KMeans

    spans = training_windows(params)
    z = style_of(models, [params.x[t][a:b] for t, a, b in spans])
    scores: dict[int, float] = {}
    if k is None:
        k, scores = choose_k(z, k_max, seed)
    km = KMeans(n_clusters=k, n_init=20, random_state=seed).fit(z)
    centres = km.cluster_centers_.astype(np.float32)
    return Presets(centres, style_to_2d(models, centres), spans, km.labels_, scores)
