"""Hidden speaking styles of the synthetic actor: the style set, per-take timelines, modulation.

The paper's actress performs emotional monologues whose style nobody annotates; the animation
model must discover it (Sec. 4.2). Our actor does the same with styles we know: each take is cut
into segments of several seconds (``style_timeline``), each with a style and an intensity,
drawn independently of the script so that style changes do not line up with sentences. The
labels are kept apart from the training data and read by evaluation only.

A style acts on the performance through per-frame *modulation channels* (``style_modulation``).
Each channel moves from its neutral value toward the style's value by the intensity:
``value = neutral + intensity * (style - neutral)``, smoothed across segment boundaries. Every
style changes what the visemes alone cannot predict: the mouth (amplitude, spread, rounding,
smile, frown, jaw), the speaking rate, the eyes (blinks, lids, brows, gaze) and the head (motion
amplitude and frequency, nods, posture). ``motion.perform_take`` reads the channels; its
docstring says how each one enters the motion.

=================  =======  =====  =====  =====  =============================================
channel            neutral  happy  angry  sad    meaning
=================  =======  =====  =====  =====  =============================================
``articulation``   1.0      1.0    1.12   0.85   scale of every mouth target (jaw and lips)
``jaw``            1.0      1.0    1.08   0.9    extra scale of ``jaw_open``
``smile``          0.0      0.9    0.0    0.0    added to ``smile_l/r`` (+ a Duchenne squint)
``frown``          0.0      0.0    0.7    0.45   added to ``frown_l/r``
``spread``         0.0      0.3    0.2    0.0    added to ``lip_stretch_l/r``
``round``          0.0      0.0    0.0    0.15   added to ``lip_pucker`` / ``lip_funnel`` (pout)
``sneer``          0.0      0.0    0.4    0.0    added to ``nose_sneer``
``rate``           1.0      1.15   1.2    0.75   speaking-rate factor (phonemes and pauses)
``blink_rate_hz``  0.33     0.4    0.2    0.17   mean blinks per second
``eyelid``         0.0      0.0    0.3    -0.4   + wide open, - drooping upper lids
``brow``           0.0      0.3    -0.9   -0.2   + ``brow_raise``, - ``brow_lower``
``brow_inner``     0.0      0.0    0.0    0.7    grief brows: raise and knit together
``brow_emph``      0.1      0.35   -0.2   0.05   brow flick on stressed syllables (- lowers)
``gaze_jitter``    1.0      1.2    0.6    0.7    saccade rate and amplitude factor
``gaze_pitch``     0.0      0.02   0.0    -0.12  mean eye pitch in radians (- looks down)
``head_amp``       1.0      1.4    1.7    0.4    head rotation/translation amplitude factor
``head_freq``      1.0      1.1    1.4    0.7    head motion frequency factor
``head_pitch``     0.0      -0.03  0.04   0.07   mean head pitch rx in radians (+ chin down)
``nod``            1.0      1.2    1.5    0.5    nod amplitude factor on stressed syllables
=================  =======  =====  =====  =====  =============================================

Neutral is the reference: a neutral segment has intensity 0 (no modulation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STYLES: tuple[str, ...] = ("neutral", "happy", "angry", "sad")
"""The style set; a label is an index into it."""
NEUTRAL = 0

#: Channel -> neutral value (the reference every style moves away from).
NEUTRAL_VALUES: dict[str, float] = {
    "articulation": 1.0, "jaw": 1.0, "smile": 0.0, "frown": 0.0, "spread": 0.0, "round": 0.0,
    "sneer": 0.0, "rate": 1.0, "blink_rate_hz": 0.33, "eyelid": 0.0, "brow": 0.0,
    "brow_inner": 0.0, "brow_emph": 0.1, "gaze_jitter": 1.0, "gaze_pitch": 0.0, "head_amp": 1.0,
    "head_freq": 1.0, "head_pitch": 0.0, "nod": 1.0,
}  # fmt: skip
MODULATION_CHANNELS: tuple[str, ...] = tuple(NEUTRAL_VALUES)
"""The channels ``style_modulation`` returns, in this order."""

#: Style -> the channels it moves, at intensity 1 (the others keep their neutral value).
STYLE_VALUES: dict[str, dict[str, float]] = {
    "neutral": {},
    "happy": {
        "articulation": 1.0, "jaw": 1.0, "smile": 0.9, "spread": 0.3, "rate": 1.15,
        "blink_rate_hz": 0.4, "brow": 0.3, "brow_emph": 0.35, "gaze_jitter": 1.2,
        "gaze_pitch": 0.02, "head_amp": 1.4, "head_freq": 1.1, "head_pitch": -0.03, "nod": 1.2,
    },
    "angry": {
        "articulation": 1.12, "jaw": 1.08, "frown": 0.7, "spread": 0.2, "sneer": 0.4, "rate": 1.2,
        "blink_rate_hz": 0.2, "eyelid": 0.3, "brow": -0.9, "brow_emph": -0.2, "gaze_jitter": 0.6,
        "head_amp": 1.7, "head_freq": 1.4, "head_pitch": 0.04, "nod": 1.5,
    },
    "sad": {
        "articulation": 0.85, "jaw": 0.9, "frown": 0.45, "round": 0.15, "rate": 0.75,
        "blink_rate_hz": 0.17, "eyelid": -0.4, "brow": -0.2, "brow_inner": 0.7,
        "brow_emph": 0.05, "gaze_jitter": 0.7, "gaze_pitch": -0.12, "head_amp": 0.4,
        "head_freq": 0.7, "head_pitch": 0.07, "nod": 0.5,
    },
}  # fmt: skip

#: Intensities of non-neutral segments are uniform in this range.
INTENSITY_RANGE = (0.4, 1.0)

MEAN_CHANNELS: tuple[str, ...] = (
    "smile", "frown", "spread", "round", "sneer", "eyelid", "brow", "brow_inner", "gaze_pitch",
    "head_pitch",
)  # fmt: skip
"""The channels that move a parameter's mean (an offset added to a target or a posture); the
others scale or time the motion: its amplitude, tempo, blinks, gaze and head rhythm."""


def dynamics_only(
    values: dict[str, dict[str, float]] = STYLE_VALUES,
) -> dict[str, dict[str, float]]:
    """The style table with every ``MEAN_CHANNELS`` entry at its neutral value: styles that
    differ in their dynamics alone (the evaluation's harder styles, ``style_dynamics``)."""
    return {s: {c: v for c, v in table.items() if c not in MEAN_CHANNELS}
            for s, table in values.items()}


@dataclass(frozen=True, eq=False)
class StyleTimeline:
    """The style of every frame of a take.

    Attributes:
        labels: (T,) int64 index into ``STYLES``.
        intensity: (T,) float32 in [0, 1]; 0 on neutral frames.
    """

    labels: np.ndarray
    intensity: np.ndarray

    def __post_init__(self) -> None:
        if self.labels.ndim != 1 or self.labels.dtype != np.int64:
            raise ValueError(
                f"labels must be (T,) int64, not {self.labels.dtype} {self.labels.shape}"
            )
        if self.intensity.shape != self.labels.shape or self.intensity.dtype != np.float32:
            raise ValueError(
                f"intensity must be {self.labels.shape} float32, not "
                f"{self.intensity.dtype} {self.intensity.shape}"
            )
        if self.labels.size and not (0 <= self.labels.min() and self.labels.max() < len(STYLES)):
            raise ValueError(f"labels must be indices into the {len(STYLES)} styles")
        if self.intensity.size and not (0 <= self.intensity.min() and self.intensity.max() <= 1):
            raise ValueError("intensity must lie in [0, 1]")

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.labels.shape[0])

    def segments(self) -> list[tuple[int, int, int, float]]:
        """Runs of constant style: ``(start, stop, label, intensity)`` frame ranges, in order."""
        key = np.stack([self.labels.astype(np.float64), self.intensity.astype(np.float64)], 1)
        edges = np.flatnonzero(np.any(np.diff(key, axis=0) != 0, axis=1)) + 1  # (S-1,)
        starts = [0, *edges.tolist()]
        stops = [*edges.tolist(), self.n_frames]
        return [
            (a, b, int(self.labels[a]), float(self.intensity[a]))
            for a, b in zip(starts, stops, strict=True)
            if b > a
        ]


def _check_fps(fps: int) -> None:
    if isinstance(fps, bool) or not isinstance(fps, int) or fps <= 0:
        raise ValueError(f"fps must be a positive int, not {fps!r}")


def _forced(force_style: tuple[str, float]) -> tuple[int, float]:
    name, intensity = force_style
    if name not in STYLES:
        raise ValueError(f"unknown style {name!r}; known: {', '.join(STYLES)}")
    if not 0.0 <= float(intensity) <= 1.0:
        raise ValueError(f"a style intensity must lie in [0, 1], not {intensity!r}")
    label = STYLES.index(name)
    return label, 0.0 if label == NEUTRAL else float(intensity)


def style_timeline(
    n_frames: int,
    rng: np.random.Generator,
    *,
    fps: int = 25,
    segment_s: tuple[float, float] = (3.0, 8.0),
    force_style: tuple[str, float] | None = None,
) -> StyleTimeline:
    """Draw the style segments of one take.

    Segment lengths are uniform in ``segment_s`` (rounded to whole frames; the last segment is
    cut at the end of the take). Each segment gets a style other than the previous segment's
    (the first one any style) and, unless neutral, an intensity uniform in ``INTENSITY_RANGE``.
    Nothing here knows the script, so style changes fall anywhere within sentences.

    Args:
        n_frames: frames in the take (T >= 1).
        rng: the only source of randomness.
        fps: frames per second.
        segment_s: (shortest, longest) segment in seconds.
        force_style: ``(name, intensity)`` for one style over the whole take (tests, figures);
            ``rng`` is then not used.

    Returns:
        The ``StyleTimeline``.

    Raises:
        ValueError: bad sizes, segment lengths or forced style.
    """
    _check_fps(fps)
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
        raise ValueError(f"n_frames must be a positive int, not {n_frames!r}")
    lo, hi = segment_s
    if not 0 < lo <= hi:
        raise ValueError(
            f"segment_s must be (shortest, longest) with 0 < shortest <= longest: {segment_s}"
        )
    labels = np.empty(n_frames, dtype=np.int64)  # (T,)
    intensity = np.empty(n_frames, dtype=np.float32)  # (T,)
    if force_style is not None:
        label, value = _forced(force_style)
        labels[:] = label
        intensity[:] = value
        return StyleTimeline(labels, intensity)
    start, prev = 0, -1
    while start < n_frames:
        length = max(1, round(float(rng.uniform(lo, hi)) * fps))
        choices = [k for k in range(len(STYLES)) if k != prev]
        label = choices[int(rng.integers(len(choices)))]
        value = 0.0 if label == NEUTRAL else float(rng.uniform(*INTENSITY_RANGE))
        labels[start : start + length] = label
        intensity[start : start + length] = value
        start, prev = start + length, label
    return StyleTimeline(labels, intensity)


def _hann_smooth(x: np.ndarray, width: int) -> np.ndarray:
    """``x`` (T,) averaged with a unit-sum Hann window of ``width`` frames, edges held."""
    if width <= 1 or x.size <= 1:
        return x
    kernel = np.hanning(width + 2)[1:-1]  # (width,) all > 0
    kernel /= kernel.sum()
    half = width // 2
    padded = np.pad(x, (half, width - 1 - half), mode="edge")  # (T + width - 1,)
    return np.convolve(padded, kernel, mode="valid")  # (T,)


def style_modulation(
    timeline: StyleTimeline,
    *,
    fps: int = 25,
    blend_s: float = 0.5,
    values: dict[str, dict[str, float]] | None = None,
) -> dict[str, np.ndarray]:
    """Per-frame modulation channels of a style timeline (table in the module docstring).

    Each channel is ``neutral + intensity * (style - neutral)`` per frame, then averaged over a
    Hann window of ``blend_s`` seconds, so that a style change fades in over about ``blend_s``
    instead of jumping (within a segment the values are constant).

    Args:
        timeline: the take's styles.
        fps: frames per second.
        blend_s: length of the cross-fade at segment boundaries (0: none).
        values: the style table (default ``STYLE_VALUES``; ``dynamics_only()`` for the
            evaluation's mean-free styles); a style it lacks is an error.

    Returns:
        ``MODULATION_CHANNELS`` -> (T,) float32 arrays.
    """
    _check_fps(fps)
    if not blend_s >= 0:
        raise ValueError(f"blend_s must be >= 0, not {blend_s!r}")
    values = STYLE_VALUES if values is None else values
    missing = [s for s in STYLES if s not in values]
    if missing:
        raise ValueError(f"the style table lacks {', '.join(missing)}")
    width = round(blend_s * fps)
    intensity = timeline.intensity.astype(np.float64)  # (T,)
    out: dict[str, np.ndarray] = {}
    for channel in MODULATION_CHANNELS:
        neutral = NEUTRAL_VALUES[channel]
        table = np.array([values[s].get(channel, neutral) - neutral for s in STYLES])  # (S,)
        raw = neutral + intensity * table[timeline.labels]  # (T,)
        out[channel] = _hann_smooth(raw, width).astype(np.float32)
    return out
