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

from training.animation_infer import animate, style_of, style_to_2d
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


GAINS = tuple(round(1.0 + 0.1 * i, 1) for i in range(11))
"""Preset strengths ``strength_gains`` tries: 1.0 to 2.0."""


def strength_gains(models: dict[str, nn.Module], presets: np.ndarray, origin: np.ndarray,
                   visemes: list[np.ndarray],
                   gains: tuple[float, ...] = GAINS) -> tuple[np.ndarray, np.ndarray]:
    """How far each preset must be pushed from ``origin`` for the model to *show* it, found
    without labels (cycle consistency): the animation net speaks ``visemes`` (windows of the
    training script) at ``origin + g (preset - origin)``, the style encoder reads the result
    back, and ``reach`` is how far along the preset's direction it lands, 1 being the preset
    itself. An MSE-trained net says less than its input style asks (the priors' mean motion, a
    muted mouth), so the reach at g = 1 falls short; the gain is the smallest g of ``gains``
    whose reach is 1 (the largest if none is). A preset at the origin keeps g = 1.

    Returns:
        (gains (k,), reach at g = 1 (k,)).
    """
    out, first = [], []
    for m in np.asarray(presets, np.float32):
        d = m - origin
        n2 = float(d @ d)
        if n2 < 1e-12:
            out.append(1.0)
            first.append(1.0)
            continue
        chosen = gains[-1]
        for g in gains:
            read = style_of(models, [animate(models, v, origin + g * d) for v in visemes])
            reach = float(((read - origin) @ d).mean() / n2)
            if g == gains[0]:
                first.append(reach)
            if reach >= 1.0:
                chosen = g
                break
        out.append(chosen)
    return np.array(out, np.float32), np.array(first, np.float32)


def script_visemes(params: FaceParams, n: int = 8) -> list[np.ndarray]:
    """``n`` windows of ``PRESET_WINDOW`` frames of the training takes' visemes, spread evenly
    over all of them: what ``strength_gains`` has the presets speak."""
    spans = training_windows(params)
    if not spans:  # a short capture: its whole training segments
        train, _ = split_segments(params)
        if not train:
            raise ValueError("no training frames to have the presets speak")
        return [s.visemes for s in train[:n]]
    picks = np.linspace(0, len(spans) - 1, min(n, len(spans))).round().astype(int)
    return [params.visemes[spans[i][0]][spans[i][1]:spans[i][2]] for i in picks]


def apply_strength(models: dict[str, nn.Module], presets: dict[str, dict],
                   visemes: list[np.ndarray]) -> dict[str, dict]:
    """``presets`` (``presets.json`` entries) pushed from ``origin`` by their
    ``strength_gains``: each entry's ``z_style`` becomes ``origin + gain (centre - origin)`` and
    its ``point_2d`` that vector's point; ``centre`` keeps the cluster centre and ``gain`` the
    push. The origin is the runtime's intensity 0 (``Engine.neutral_z``): the preset named
    ``neutral``, else the zero style. Gains are always found from the centres, so applying it
    twice changes nothing."""
    names = list(presets)
    centres = np.stack([np.asarray(presets[n].get("centre", presets[n]["z_style"]), np.float32)
                        for n in names])
    origin_name = "neutral" if "neutral" in presets else "the zero style"
    origin = (centres[names.index("neutral")] if "neutral" in presets
              else np.zeros(centres.shape[1], np.float32))
    gains, reach = strength_gains(models, centres, origin, visemes)
    pushed = origin[None] + gains[:, None] * (centres - origin[None])
    points = style_to_2d(models, pushed.astype(np.float32))
    out = {}
    for i, n in enumerate(names):
        desc = presets[n].get("description", "").split(" (pushed ")[0]
        out[n] = {**presets[n], "z_style": [float(v) for v in pushed[i]],
                  "point_2d": [float(v) for v in points[i]],
                  "centre": [float(v) for v in centres[i]], "gain": round(float(gains[i]), 3),
                  "description": f"{desc} (pushed x{gains[i]:g} from {origin_name}: the net "
                                 f"showed {reach[i]:.2f} of the centre)"}
    return out
