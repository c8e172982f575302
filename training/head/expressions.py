"""The full set of named expression shapes, as position deltas at full strength (weight 1).

These stand in for the FaceWarehouse expressions the paper transfers onto its template: each is a
smooth, local displacement field over the neutral head. "_l" / "_r" are the actor's left (+x) and
right (-x). The synthetic actor animates this full set; the runtime only sees their PCA-6
compression (``training.head.build``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from training.head import mesh
from training.head import surface as sf

EXPRESSION_NAMES = (
    "jaw_open", "lip_funnel", "lip_pucker", "lip_stretch_l", "lip_stretch_r", "lip_press",
    "smile_l", "smile_r", "frown_l", "frown_r", "upper_lip_raise", "lower_lip_depress",
    "cheek_puff", "brow_raise", "brow_lower", "blink_l", "blink_r", "eye_squint_l", "eye_squint_r",
    "nose_sneer", "mouth_left", "mouth_right", "tongue_tip",
)  # fmt: skip
#: Expressions that move no geometry: the dynamic mouth texture draws them (the tongue tip
#: raised to the teeth and the ridge behind them, for dental and alveolar consonants).
TEXTURE_ONLY = ("tongue_tip",)

#: Full "jaw_open" turns the jaw by this much (radians) about ``surface.JAW_HINGE``.
JAW_OPEN_RAD = 0.21


class _Fields:
    """Region weights shared by the expression definitions."""

    def __init__(self, g: mesh.HeadGeometry, normals: np.ndarray) -> None:
        self.g = g
        self.p = g.vertices
        self.n = normals.astype(np.float64)
        self.x, self.y, self.z = self.p[:, 0], self.p[:, 1], self.p[:, 2]
        part = np.asarray(mesh.PART_NAMES)[g.part]
        skin = ~np.isin(part, ("ears", "mouth_cavity"))
        # Features live on the front; inner lips and cavity count as front.
        self.front = np.where(skin, sf.frontness(g.phi), 0.0)
        self.front[np.isin(part, ("lips",))] = 1.0
        self.mouth = part == "mouth_cavity"
        self.lower = g.lower.astype(np.float64)
        self.upper = 1.0 - self.lower

    def region(self, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
        return sf.gauss(self.x, self.y, cx, cy, sx, sy) * self.front

    def lips(self, sx: float = 0.020, sy: float = 0.011) -> np.ndarray:
        w = np.exp(-0.5 * ((self.x / sx) ** 4 + ((self.y - sf.Y_SEAM) / sy) ** 2)) * self.front
        return np.where(self.mouth, 0.0, w)

    def corner(self, side: int, s: float = 0.012) -> np.ndarray:
        return np.where(self.mouth, 0.0, self.region(side * sf.MOUTH_HALF_WIDTH, sf.Y_SEAM, s, s))

    def eye(self, side: int, scale: float = 1.0) -> np.ndarray:
        r2 = ((self.x - side * sf.EYE_X) / (0.016 * scale)) ** 2
        r2 += ((self.y - sf.Y_EYES) / (0.011 * scale)) ** 2
        return sf.smoothstep(1.6, 1.0, np.sqrt(r2)) * self.front

    @staticmethod
    def vec(dx=0.0, dy=0.0, dz=0.0) -> np.ndarray:
        return np.stack(np.broadcast_arrays(dx, dy, dz), -1).astype(np.float64)


def _lens(f: _Fields) -> np.ndarray:
    """1 at the middle of the mouth, falling toward the corners."""
    return np.sqrt(np.clip(1.0 - (f.x / sf.MOUTH_HALF_WIDTH) ** 2, 0.12, 1.0))


def _jaw_weight(f: _Fields) -> np.ndarray:
    """How much each vertex follows the jaw: 1 on the lower lip and chin, 0 above the mouth line,
    fading toward the neck and the back, with a soft band on the cheeks beside the mouth."""
    band = 0.002 + 0.8 * np.clip(np.abs(f.x) - sf.MOUTH_HALF_WIDTH, 0, None)
    # Skewed downward so the mouth corners themselves stay nearly put (weight ~0.03).
    side = sf.smoothstep(sf.Y_SEAM + 0.5 * band, sf.Y_SEAM - band - 0.006, f.y)
    inner = np.abs(f.x) < sf.MOUTH_HALF_WIDTH
    # Near the mouth line the lower lip opens less toward the corners: a lens, not a box.
    near = np.exp(-0.5 * ((f.y - sf.Y_SEAM) / 0.010) ** 2)
    lower = f.lower * (1.0 - (1.0 - _lens(f)) * near)
    w = np.where(inner & (f.front > 0.5), lower, side)
    w *= sf.smoothstep(-0.128, -0.102, f.y) * sf.smoothstep(-0.015, 0.035, f.z)
    cavity = sf.smoothstep(mesh.CAVITY_CENTER[1] + 0.006, mesh.CAVITY_CENTER[1] - 0.006, f.y)
    w = np.where(f.mouth, cavity, w)
    part = np.asarray(mesh.PART_NAMES)[f.g.part]
    return np.where(part == "ears", 0.0, w)


def _jaw_open(f: _Fields) -> np.ndarray:
    w = _jaw_weight(f)[:, None]
    c, s = np.cos(JAW_OPEN_RAD), np.sin(JAW_OPEN_RAD)
    r = f.p - sf.JAW_HINGE
    turned = np.stack([r[:, 0], c * r[:, 1] - s * r[:, 2], s * r[:, 1] + c * r[:, 2]], 1)
    lift = 0.0025 * _lens(f) * np.exp(-0.5 * ((f.y - sf.Y_SEAM - 0.004) / 0.006) ** 2)
    lift *= f.upper * (np.abs(f.x) < sf.MOUTH_HALF_WIDTH) * (f.front > 0.5) * (~f.mouth)
    return w * (turned + sf.JAW_HINGE - f.p + np.array([0.0, 0.0, 0.005])) + f.vec(dy=lift)


def _blink(f: _Fields, side: int) -> np.ndarray:
    lid = sf.Y_EYES - 0.003  # eyelids meet below the eye's centre
    w = f.eye(side)
    return f.vec(dy=-(f.y - lid) * 0.92 * w, dz=0.0015 * w)


def _definitions(f: _Fields) -> dict[str, Callable[[], np.ndarray]]:
    lips, lu, ll = f.lips(), f.lips() * f.upper, f.lips() * f.lower
    cheek = {s: f.region(s * 0.042, -0.012, 0.014, 0.014) for s in (1, -1)}
    return {
        "jaw_open": lambda: _jaw_open(f),
        "lip_funnel": lambda: f.vec(-0.25 * f.x * lips, 0.0015 * lu - 0.0025 * ll, 0.007 * lips),
        "lip_pucker": lambda: f.vec(-0.40 * f.x * lips, -0.001 * lu + 0.001 * ll, 0.011 * lips),
        "lip_stretch_l": lambda: f.vec(
            0.007 * f.corner(1, 0.016), 0.0, -0.003 * f.corner(1, 0.016)
        ),
        "lip_stretch_r": lambda: f.vec(
            -0.007 * f.corner(-1, 0.016), 0.0, -0.003 * f.corner(-1, 0.016)
        ),
        "lip_press": lambda: f.vec(0.0, -0.0015 * lu + 0.0015 * ll, -0.002 * lips),
        "smile_l": lambda: f.vec(
            0.006 * f.corner(1),
            0.007 * f.corner(1) + 0.003 * cheek[1],
            -0.003 * f.corner(1) + 0.003 * cheek[1],
        ),
        "smile_r": lambda: f.vec(
            -0.006 * f.corner(-1),
            0.007 * f.corner(-1) + 0.003 * cheek[-1],
            -0.003 * f.corner(-1) + 0.003 * cheek[-1],
        ),
        "frown_l": lambda: f.vec(-0.001 * f.corner(1), -0.006 * f.corner(1), 0.0),
        "frown_r": lambda: f.vec(0.001 * f.corner(-1), -0.006 * f.corner(-1), 0.0),
        "upper_lip_raise": lambda: f.vec(0.0, 0.004 * lu, 0.001 * lu),
        "lower_lip_depress": lambda: f.vec(0.0, -0.005 * ll, 0.002 * ll),
        "cheek_puff": lambda: (
            0.009
            * f.n
            * (f.region(0.045, -0.04, 0.015, 0.016) + f.region(-0.045, -0.04, 0.015, 0.016))[
                :, None
            ]
        ),
        "brow_raise": lambda: f.vec(dy=0.006 * f.region(0.0, 0.036, 0.050, 0.012)),
        "brow_lower": lambda: f.vec(
            -0.003 * np.sign(f.x) * f.region(0.0, 0.034, 0.030, 0.008),
            -0.004 * f.region(0.0, 0.034, 0.045, 0.008),
            0.001 * f.region(0.0, 0.034, 0.045, 0.008),
        ),
        "blink_l": lambda: _blink(f, 1),
        "blink_r": lambda: _blink(f, -1),
        "eye_squint_l": lambda: f.vec(dy=0.0025 * f.eye(1) * (f.y < sf.Y_EYES) + 0.0015 * cheek[1]),
        "eye_squint_r": lambda: f.vec(
            dy=0.0025 * f.eye(-1) * (f.y < sf.Y_EYES) + 0.0015 * cheek[-1]
        ),
        "nose_sneer": lambda: f.vec(
            dy=0.003
            * (f.region(0.012, -0.02, 0.007, 0.007) + f.region(-0.012, -0.02, 0.007, 0.007))
            + 0.0015 * lu
        ),
        "mouth_left": lambda: f.vec(dx=0.006 * f.lips(0.03, 0.014)),
        "mouth_right": lambda: f.vec(dx=-0.006 * f.lips(0.03, 0.014)),
        "tongue_tip": lambda: np.zeros_like(f.p),
    }


def expression_deltas(g: mesh.HeadGeometry, normals: np.ndarray) -> np.ndarray:
    """Return the (E, V, 3) float64 deltas of ``EXPRESSION_NAMES`` for the neutral geometry."""
    defs = _definitions(_Fields(g, normals))
    return np.stack([defs[name]() for name in EXPRESSION_NAMES])
