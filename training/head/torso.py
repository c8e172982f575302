"""Shoulders and an upper torso in a crew-neck shirt, and how much of the body follows the head.

A head on a tube of neck reads as a mannequin. The torso is a loft of superellipse rings, as the
skin is (``surface``), from a crew collar that stands a few millimetres off the neck (lower in
front) down over the trapezius slope and the shoulders to below the frame. The neck goes on
inside the shirt, so the two surfaces need no seam.

The body does not turn with the head. Each vertex has a ``follow`` weight (1: moves with the
head pose, 0: stays with the body), and the rasterizer blends the two transforms
(``HeadModel.posed`` does the same on the CPU): the head and the face follow fully, the neck
fades from 1 under the chin to 0 inside the collar, and the shirt stays put. So a nod bends the
neck instead of swinging the shoulders.

Proportions (head coordinates, metres): the collar at 0.140 m below the head pivot at the back
and 0.158 m in front; shoulders 0.41 m across at the deltoids (biacromial breadth is about
0.40 m in men, 0.36 m in women); chest 0.20 m deep.

The shirt is painted into its own chart of the atlas (``CHART``): a colour with a woven grain,
soft folds and a hemmed collar.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from training.head import surface as sf

#: The torso's atlas chart (u0, v0, u1, v1): the strip right of the ear charts.
CHART = (0.245, 0.885, 0.995, 0.995)
N_RINGS, N_AROUND = 16, 56
#: Knots down the shirt, s from the collar (0) to the bottom (1): centre height y, half-width a,
#: front and back depth zf / zb, superellipse exponent n, and how much lower the front is (dip).
_KNOTS = np.array([
    # s     y       a      zf     zb     n    dip
    [0.00, -0.140, 0.064, 0.054, 0.072, 2.0, 0.018],
    [0.06, -0.147, 0.076, 0.057, 0.075, 2.1, 0.016],
    [0.15, -0.158, 0.108, 0.062, 0.080, 2.5, 0.011],
    [0.28, -0.172, 0.144, 0.069, 0.086, 2.9, 0.005],
    [0.42, -0.188, 0.172, 0.077, 0.091, 3.2, 0.002],
    [0.58, -0.210, 0.193, 0.086, 0.096, 3.5, 0.000],
    [0.75, -0.245, 0.204, 0.094, 0.100, 3.6, 0.000],
    [1.00, -0.320, 0.206, 0.100, 0.103, 3.6, 0.000],
])  # fmt: skip
#: The neck follows the head fully above FOLLOW_TOP (under the chin) and not at all below
#: FOLLOW_BOTTOM (inside the collar), with a smooth step between.
FOLLOW_TOP, FOLLOW_BOTTOM = -0.115, -0.160
#: The default shirt: a muted slate blue.
SHIRT = (70.0, 84.0, 104.0)


def ring_point(s: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Points (..., 3) of the shirt at ``s`` down from the collar and azimuth ``phi``."""
    s, phi = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(phi, np.float64))
    y, a, zf, zb, n, dip = (sf._pchip(_KNOTS[:, 0], _KNOTS[:, k], s) for k in range(1, 7))
    e = 2.0 / n
    c = np.cos(phi)
    x = a * np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** e
    z = np.where(c >= 0, zf, zb) * np.sign(c) * np.abs(c) ** e
    front = np.clip(c, 0.0, 1.0) ** 2
    return np.stack([x, y - dip * front, z], axis=-1)


def torso_grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(points (R, C, 3), uvs (R, C, 2), faces (F, 3))`` of the shirt, faces indexing the
    grid in row-major order; column C - 1 repeats column 0 at u = u1 (the chart's seam, at the
    back)."""
    s = np.linspace(0.0, 1.0, N_RINGS + 1) ** 1.3  # denser at the collar and the shoulders
    phi = np.linspace(-np.pi, np.pi, N_AROUND + 1)
    S, P = np.meshgrid(s, phi, indexing="ij")
    pts = ring_point(S, P)
    u0, v0, u1, v1 = CHART
    uv = np.stack([u0 + (u1 - u0) * (P + np.pi) / (2 * np.pi), v0 + (v1 - v0) * S], -1)
    idx = np.arange(S.size).reshape(S.shape)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                            np.stack([b, c, d], -1).reshape(-1, 3)])  # fmt: skip
    return pts, uv, faces


def follow_weights(vertices: np.ndarray, torso: np.ndarray) -> np.ndarray:
    """(V,) float32: 1 on the head, a smooth step down the neck, 0 on the shirt (``torso``)."""
    y = np.asarray(vertices, np.float64)[:, 1]
    w = sf.smoothstep(FOLLOW_BOTTOM, FOLLOW_TOP, y)
    return np.where(torso, 0.0, w).astype(np.float32)


def paint_torso(img: np.ndarray, size: int, shirt: np.ndarray,
                noise: Callable[[tuple[int, int], tuple[int, int]], np.ndarray]) -> None:
    """Paint the shirt's chart into the (size, size, 3) float atlas ``img``; ``noise(shape,
    cells)`` is the atlas painter's smooth value noise in [-1, 1] on its own stream."""
    u0, v0, u1, v1 = CHART
    x0, y0, x1, y1 = (round(c * size) for c in (u0, v0, u1, v1))
    h, w = y1 - y0, x1 - x0
    s = (np.arange(h)[:, None] + 0.5) / h  # down from the collar
    phi = (np.arange(w)[None, :] + 0.5) / w * 2 * np.pi - np.pi
    folds = 0.07 * noise((h, w), (3, 24)) * sf.smoothstep(0.1, 0.5, s)
    grain = 0.035 * noise((h, w), (h // 2, w // 2))
    weave = 0.02 * np.sin(np.arange(w)[None, :] * 2.1) * np.sin(np.arange(h)[:, None] * 1.9)
    hem = 1.0 - 0.16 * np.exp(-0.5 * ((s - 0.03) / 0.018) ** 2)  # the collar's rolled hem
    inside = 1.0 - 0.35 * (s < 0.012)  # the collar's lip, where the inside shows
    shade = (1.0 + folds + grain + weave) * hem * inside * (1.0 - 0.04 * np.cos(phi) ** 2)
    img[y0:y1, x0:x1] = shirt * shade[..., None]
