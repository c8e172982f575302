"""The head's base surface: a lofted profile in (azimuth, t) plus facial relief.

The skin of cranium, face and neck is one parametric surface. ``t`` runs from the crown (0) to the
base of the neck (1); the azimuth ``phi`` is 0 at the front and +-pi at the back, +phi toward +x
(the actor's left). Each ``t`` has a superellipse cross-section whose height, half-width, front and
back depth and exponent come from a monotone-cubic interpolation of landmark knots (crown, brow,
eyes, nose, mouth, chin, throat, neck). Nose, eye sockets, brows, cheekbones, lips and chin are
Gaussian relief added along +z on the front. The same functions give the 3D point of every texel
of the atlas, so the painter and the mesh agree to the texel.

Units are metres in head coordinates (see ``avatar_runtime.render.head``).
"""

from __future__ import annotations

import numpy as np

#: Row parameters of the grid: sparse on the cranium and neck, dense (0.01) over the face, where
#: the triangles are seen; the count is what the CPU rasterizer pays for (about 0.3 us each).
ROW_T = np.concatenate([
    np.linspace(0.0, 0.30, 13)[:-1],  # cranium cap
    np.linspace(0.30, 0.80, 51)[:-1],  # face
    np.linspace(0.80, 1.00, 9),  # neck
])
N_ROWS = len(ROW_T) - 1
N_COLS = 104
#: The mouth line is grid row SEAM_ROW; its vertices inside MOUTH_HALF_WIDTH are split in two.
SEAM_ROW = 12 + 30
T_SEAM = float(ROW_T[SEAM_ROW])
MOUTH_HALF_WIDTH = 0.025
#: Compression of azimuth sampling toward the back: the front gets 2x the texels and columns.
AZIMUTH_WARP = 0.5

# Cranium cap: an ellipsoid from the crown (theta = 0) to 80 degrees, over t in [0, 0.30].
_CAP_CENTER_Y, _CAP_RY, _CAP_RX, _CAP_RZF, _CAP_RZB = 0.028, 0.097, 0.077, 0.094, 0.104

# Knots below the cap: t, y (height), a (half-width), zf / zb (front / back depth), n (exponent).
_FACE_KNOTS = np.array(
    [
        [0.34, 0.036, 0.0755, 0.094, 0.101, 2.3],  # brow
        [0.40, 0.020, 0.0745, 0.092, 0.098, 2.3],  # eyes
        [0.46, 0.002, 0.0730, 0.093, 0.093, 2.3],  # cheekbones
        [0.52, -0.022, 0.0695, 0.094, 0.085, 2.3],  # nose base
        [0.56, -0.038, 0.0685, 0.095, 0.076, 2.3],  # upper lip
        [T_SEAM, -0.052, 0.0650, 0.095, 0.068, 2.3],  # mouth line
        [0.64, -0.066, 0.0620, 0.094, 0.064, 2.2],  # lower lip
        [0.69, -0.084, 0.0560, 0.089, 0.062, 2.0],  # chin
        [0.73, -0.098, 0.0520, 0.074, 0.062, 1.9],  # chin bottom
        [0.77, -0.106, 0.0530, 0.052, 0.063, 2.0],  # under the chin
        [0.81, -0.118, 0.0550, 0.045, 0.064, 2.0],  # throat
        [0.90, -0.160, 0.0570, 0.046, 0.066, 2.0],  # neck
        [1.00, -0.205, 0.0640, 0.052, 0.074, 2.0],  # neck base
    ]
)

Y_SEAM = -0.052
Y_EYES = 0.018
EYE_X = 0.032
#: Where the jaw rotates (in front of the ear canal) and how far a full "jaw_open" turns it.
JAW_HINGE = np.array([0.0, 0.005, -0.005])


def _knots() -> np.ndarray:
    theta = np.radians(np.arange(0.0, 81.0, 10.0))
    cap = np.stack(
        [
            0.30 * theta / theta[-1],
            _CAP_CENTER_Y + _CAP_RY * np.cos(theta),
            _CAP_RX * np.sin(theta),
            _CAP_RZF * np.sin(theta),
            _CAP_RZB * np.sin(theta),
            np.full_like(theta, 2.2),
        ],
        axis=1,
    )
    return np.concatenate([cap, _FACE_KNOTS])


def _pchip(x: np.ndarray, y: np.ndarray, xq: np.ndarray) -> np.ndarray:
    """Monotone cubic Hermite interpolation (Fritsch-Carlson): smooth, no overshoot."""
    h = np.diff(x)
    d = np.diff(y) / h
    m = np.zeros_like(y)
    m[0], m[-1] = d[0], d[-1]
    for k in range(1, len(x) - 1):
        if d[k - 1] * d[k] > 0:
            w1, w2 = 2 * h[k] + h[k - 1], h[k] + 2 * h[k - 1]
            m[k] = (w1 + w2) / (w1 / d[k - 1] + w2 / d[k])
    idx = np.clip(np.searchsorted(x, xq) - 1, 0, len(x) - 2)
    s = (xq - x[idx]) / h[idx]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * y[idx] + h10 * h[idx] * m[idx] + h01 * y[idx + 1] + h11 * h[idx] * m[idx + 1]


_KNOTS = _knots()


def profile(t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Cross-section parameters ``(y, a, zf, zb, n)`` at ``t`` (any shape)."""
    t = np.asarray(t, dtype=np.float64)
    return tuple(_pchip(_KNOTS[:, 0], _KNOTS[:, k], t) for k in range(1, 6))


def azimuth(u: np.ndarray) -> np.ndarray:
    """Azimuth phi in [-pi, pi] of texture coordinate u in [0, 1] (front at u = 0.5)."""
    x = 2.0 * np.asarray(u, dtype=np.float64) - 1.0
    return np.pi * (x - AZIMUTH_WARP * np.sin(np.pi * x) / np.pi)


def _sgnpow(c: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.sign(c) * np.abs(c) ** p


def smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    """Hermite step from 0 at ``e0`` to 1 at ``e1`` (either order)."""
    s = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def gauss(x: np.ndarray, y: np.ndarray, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
    """Unnormalised 2D Gaussian, 1 at (cx, cy)."""
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def base_point(phi: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points (..., 3) of the lofted surface before relief."""
    y, a, zf, zb, n = profile(t)
    e = 2.0 / n
    x = a * _sgnpow(np.sin(phi), e)
    c = np.cos(phi)
    z = np.where(c >= 0, zf, zb) * _sgnpow(c, e)
    return np.stack([x, y, z], axis=-1)


def frontness(phi: np.ndarray) -> np.ndarray:
    """1 on the face, fading to 0 toward the sides; the relief and face paint use it."""
    return smoothstep(0.25, 0.65, np.cos(phi))


def nose_relief(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Forward displacement of the nose: bridge, tip and wings (alae)."""
    ys = np.array([0.030, 0.018, 0.004, -0.010, -0.016, -0.022, -0.027, -0.032])
    amp = np.array([0.000, 0.004, 0.011, 0.022, 0.026, 0.020, 0.008, 0.000])
    wid = np.array([0.007, 0.006, 0.007, 0.009, 0.010, 0.010, 0.009, 0.008])
    yq = np.clip(y, ys[-1], ys[0])
    a = np.interp(-yq, -ys, amp) * ((y <= ys[0]) & (y >= ys[-1]))
    w = np.interp(-yq, -ys, wid)
    ridge = a * np.exp(-0.5 * (x / w) ** 2)
    wings = 0.006 * (
        gauss(x, y, 0.012, -0.021, 0.005, 0.005) + gauss(x, y, -0.012, -0.021, 0.005, 0.005)
    )
    return ridge + wings


def face_relief(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Forward displacement (metres) of the facial features at base position (x, y)."""
    ax = np.abs(x)
    dz = nose_relief(x, y)
    dz -= 0.011 * gauss(ax, y, EYE_X, Y_EYES, 0.017, 0.011)  # eye sockets
    dz += 0.006 * gauss(ax, y, EYE_X, Y_EYES - 0.001, 0.010, 0.006)  # eyeballs under the lids
    dz += 0.004 * gauss(ax, y, 0.030, 0.033, 0.022, 0.006)  # brow ridge
    dz += 0.006 * gauss(ax, y, 0.047, -0.004, 0.013, 0.013)  # cheekbones
    dz += 0.0055 * gauss(ax, y, 0.0, Y_SEAM + 0.0065, 0.017, 0.0045)  # upper lip
    dz += 0.0060 * gauss(ax, y, 0.0, Y_SEAM - 0.0075, 0.015, 0.0055)  # lower lip
    dz -= 0.0025 * gauss(ax, y, 0.0, Y_SEAM - 0.017, 0.014, 0.004)  # groove under the lower lip
    dz -= 0.0015 * gauss(ax, y, 0.0, Y_SEAM + 0.016, 0.003, 0.005)  # philtrum
    dz += 0.0060 * gauss(ax, y, 0.0, -0.086, 0.013, 0.009)  # chin
    return dz


#: Hair stands this far off the scalp (metres), fading in over 2 cm above the hairline.
HAIR_VOLUME = 0.009
HAIR_CENTER = np.array([0.0, 0.015, -0.01])


def surface_point(phi: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points (..., 3) of the final skin surface (loft + relief on the front + hair volume)."""
    p = base_point(phi, t)
    dz = face_relief(p[..., 0], p[..., 1]) * frontness(phi)
    p = p + np.stack([np.zeros_like(dz), np.zeros_like(dz), dz], axis=-1)
    hl = hairline(phi)
    hair = HAIR_VOLUME * smoothstep(hl - 0.004, hl + 0.02, p[..., 1])
    hair *= 1.0 + 1.3 * smoothstep(0.04, 0.11, p[..., 1])  # fuller on top than at the sides
    radial = p - HAIR_CENTER
    radial /= np.maximum(np.linalg.norm(radial, axis=-1, keepdims=True), 1e-9)
    return p + hair[..., None] * radial


#: The hairline by |azimuth| (radians): a forehead about 5 cm above the brows, the temples a
#: little receded, sideburns down to the ear's middle, the hair wrapped over the ear (which sits
#: at about 1.65 rad) and the nape low at the back.
_HAIRLINE = np.array([
    [0.00, 0.086], [0.55, 0.092], [0.95, 0.070], [1.22, 0.034], [1.38, 0.002],
    [1.50, 0.030], [1.66, 0.040], [1.86, 0.018], [2.40, -0.040], [np.pi, -0.066],
])  # fmt: skip


def hairline(phi: np.ndarray) -> np.ndarray:
    """Height y above which the scalp is hair, by azimuth (module constant ``_HAIRLINE``)."""
    return _pchip(_HAIRLINE[:, 0], _HAIRLINE[:, 1], np.abs(np.asarray(phi, np.float64)))
