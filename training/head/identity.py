"""Who the synthetic actor is: face proportions, skin tone, eye colour and hair, drawn from a seed.

The default actor is ``DEFAULT_IDENTITY``: no deformation and the default palette, so its head,
atlas and dataset stay byte-identical to what they were before identities existed. Any other
actor is ``Identity.from_seed(seed)`` (``avatar synth --actor SEED``); ``HELD_OUT_ACTOR`` is the
one nothing is tuned on (docs/capture.md).

The proportions are a smooth displacement field over the default head's neutral vertices, so a
point keeps its texture coordinates and its part, the split mouth stays closed at b = 0 (its two
copies of each seam vertex are one position, so they move as one) and the expression deltas are
the default actor's, carried over unchanged: the PCA blendshapes, and so the meaning of b, are the
same for every actor, which is what lets the capture stage's fit be scored against the truth b.

Field terms (metres in head coordinates, front terms weighted by ``surface.frontness``):

| parameter | what it moves | range |
|---|---|---|
| ``scale`` (x, y, z) | the whole head about its centre | 0.94-1.06, 0.95-1.05, 0.95-1.05 |
| ``jaw`` | widens (+) or narrows the lower face, mouth line to under the chin | -0.10..+0.12 |
| ``cheeks`` | cheekbone fullness, forward | -3..+4 mm |
| ``nose`` | nose projection, a factor on its relief | -0.20..+0.30 |
| ``brow`` | brow ridge, forward | -2..+3 mm |
| ``lips`` | lip fullness, a factor on their relief | -0.25..+0.35 |
| ``mouth_width`` | stretches the mouth region sideways | -0.08..+0.10 |
| ``chin`` | chin projection | -3..+4 mm |
| ``hair_volume`` | hair thickness off the scalp | -3..+8 mm |
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from training.head import surface as sf
from training.head.atlas import DEFAULT_PALETTE, Palette

#: The held-out actor of the capture evaluation: nothing is tuned on it (docs/capture.md).
HELD_OUT_ACTOR = 2
#: The actor the capture stage is developed and tested on.
DEV_ACTOR = 1
#: Centre of the whole-head scaling (head coordinates, metres).
SCALE_CENTRE = np.array([0.0, 0.0, -0.005])

#: Skin tones, light to dark (RGB, lit albedo as the atlas paints it), interpolated.
SKIN_TONES = np.array([
    [240.0, 200.0, 178.0], [224.0, 172.0, 146.0], [200.0, 146.0, 112.0],
    [168.0, 116.0, 84.0], [124.0, 82.0, 58.0], [88.0, 58.0, 42.0],
])  # fmt: skip
IRIS_COLOURS = {
    "brown": (92.0, 60.0, 38.0), "dark brown": (58.0, 38.0, 26.0), "hazel": (112.0, 88.0, 50.0),
    "green": (82.0, 108.0, 76.0), "blue": (72.0, 98.0, 122.0), "grey": (108.0, 116.0, 122.0),
}  # fmt: skip
HAIR_COLOURS = {
    "black": (24.0, 20.0, 18.0), "dark brown": (50.0, 35.0, 26.0), "brown": (92.0, 62.0, 40.0),
    "auburn": (118.0, 58.0, 34.0), "blond": (172.0, 136.0, 86.0), "grey": (150.0, 146.0, 140.0),
}  # fmt: skip
_DEFAULT_SKIN = np.array(DEFAULT_PALETTE.skin)


#: The range each proportion is drawn from (the module docstring's table).
SHAPE_RANGES: dict[str, tuple[float, float]] = {
    "jaw": (-0.10, 0.12), "cheeks": (-0.003, 0.004), "nose": (-0.20, 0.30),
    "brow": (-0.002, 0.003), "lips": (-0.25, 0.35), "mouth_width": (-0.08, 0.10),
    "chin": (-0.003, 0.004), "hair_volume": (-0.003, 0.008),
}  # fmt: skip
SCALE_RANGES = ((0.94, 1.06), (0.95, 1.05), (0.95, 1.05))


@dataclass(frozen=True)
class Identity:
    """One actor's proportions and colours (module docstring); all zeros is the default face."""

    seed: int | None = None
    """The seed it was drawn from; None: the default actor."""
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    jaw: float = 0.0
    cheeks: float = 0.0
    nose: float = 0.0
    brow: float = 0.0
    lips: float = 0.0
    mouth_width: float = 0.0
    chin: float = 0.0
    hair_volume: float = 0.0
    palette: Palette = field(default_factory=Palette)
    names: dict[str, str] = field(default_factory=dict)
    """What the colours are called (``skin``, ``iris``, ``hair``), for the docs."""

    @property
    def is_default(self) -> bool:
        return self == DEFAULT_IDENTITY

    @classmethod
    def from_seed(cls, seed: int) -> Identity:
        """A random actor, deterministic per seed (seed 0 too: only ``DEFAULT_IDENTITY`` is the
        default actor)."""
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"an actor seed is an int >= 0, not {seed!r}")
        rng = np.random.default_rng([seed, 0x41435452])  # "ACTR": its own stream
        shape = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in SHAPE_RANGES.items()}
        sx, sy, sz = (float(rng.uniform(lo, hi)) for lo, hi in SCALE_RANGES)
        scale = (sx, sy, sz)
        tone = float(rng.uniform(0.0, len(SKIN_TONES) - 1))
        i = min(int(tone), len(SKIN_TONES) - 2)
        skin = SKIN_TONES[i] + (tone - i) * (SKIN_TONES[i + 1] - SKIN_TONES[i])
        iris_name = str(rng.choice(sorted(IRIS_COLOURS)))
        hair_name = str(rng.choice(sorted(HAIR_COLOURS)))
        hair = np.array(HAIR_COLOURS[hair_name])
        lip_tint = rng.uniform(0.94, 1.06, 3)
        palette = Palette(
            skin=_rgb(skin),
            cheek=_rgb(_like(skin, DEFAULT_PALETTE.cheek)),
            crease=_rgb(_like(skin, DEFAULT_PALETTE.crease)),
            nostril=_rgb(_like(skin, DEFAULT_PALETTE.nostril)),
            hair=_rgb(hair),
            brow=_rgb(np.minimum(hair * 1.1 + 8.0, 200.0)),
            lash=_rgb(np.minimum(hair * 0.6, 40.0)),
            lip=_rgb(_like(skin, DEFAULT_PALETTE.lip) * lip_tint),
            pale_lip=_rgb(_like(skin, DEFAULT_PALETTE.pale_lip) * lip_tint),
            iris=IRIS_COLOURS[iris_name],
        )
        names = {"skin": f"tone {tone:.2f} of 0 (light) to {len(SKIN_TONES) - 1} (dark)",
                 "iris": iris_name, "hair": hair_name}  # fmt: skip
        return cls(seed=seed, scale=scale, palette=palette, names=names, **shape)

    def describe(self) -> dict:
        """A JSON-ready record (what ``avatar synth --actor`` writes beside its truth)."""
        d = asdict(self)
        d["palette"] = {k: [round(c, 1) for c in v] for k, v in d["palette"].items()}
        return d

    def deform(self, vertices: np.ndarray) -> np.ndarray:
        """The neutral ``(V, 3)`` vertices of this actor from the default actor's (float64).

        The default identity returns ``vertices`` itself (bit-identical by construction).
        """
        if self.is_default:
            return vertices
        p = np.asarray(vertices, dtype=np.float64)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        ax = np.abs(x)
        front = sf.frontness(np.arctan2(x, z))
        dz = (self.cheeks * sf.gauss(ax, y, 0.047, -0.004, 0.013, 0.013)
              + self.nose * sf.nose_relief(x, y)
              + self.brow * sf.gauss(ax, y, 0.030, 0.033, 0.022, 0.006)
              + self.lips * (0.0055 * sf.gauss(ax, y, 0.0, sf.Y_SEAM + 0.0065, 0.017, 0.0045)
                             + 0.0060 * sf.gauss(ax, y, 0.0, sf.Y_SEAM - 0.0075, 0.015, 0.0055))
              + self.chin * sf.gauss(ax, y, 0.0, -0.086, 0.013, 0.009)) * front  # fmt: skip
        lower = sf.smoothstep(sf.Y_SEAM + 0.005, sf.Y_SEAM - 0.03, y) * sf.smoothstep(
            -0.15, -0.11, y) * sf.smoothstep(-0.05, 0.0, z)  # fmt: skip
        widen = (1.0 + self.jaw * lower
                 + self.mouth_width * sf.gauss(x, y, 0.0, sf.Y_SEAM, 0.045, 0.016))  # fmt: skip
        out = np.stack([x * widen, y, z + dz], axis=1)
        if self.hair_volume:
            hl = sf.hairline(np.arctan2(x, z))
            hair = self.hair_volume * sf.smoothstep(hl - 0.004, hl + 0.02, y)
            radial = p - sf.HAIR_CENTER
            radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
            out += hair[:, None] * radial
        return SCALE_CENTRE + (out - SCALE_CENTRE) * np.asarray(self.scale)


def _like(skin: np.ndarray, default: tuple[float, float, float]) -> np.ndarray:
    """A colour that relates to ``skin`` as ``default`` relates to the default skin."""
    return np.asarray(skin) * (np.asarray(default) / _DEFAULT_SKIN)


def _rgb(c: np.ndarray) -> tuple[float, float, float]:
    r, g, b = (float(round(v, 1)) for v in np.clip(c, 0.0, 255.0))
    return (r, g, b)


DEFAULT_IDENTITY = Identity()

