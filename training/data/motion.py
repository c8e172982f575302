"""The synthetic actor's performance: per-frame expression weights, gaze and head pose of a take.

``perform_take`` chains: ``styles.style_timeline`` -> ``styles.style_modulation`` ->
``script.write_script`` (rate from the modulation) -> the motion below, every part modulated by
the style channels (their table is in ``styles``).

**Mouth.** Each viseme has a target over the full expression set (weights at rate 1, before
style):

====  =====================================================================================
sil   rest (all 0)
PP    lip_press 0.85, jaw_open 0.03
FF    lower_lip_depress -0.5 (lower lip up under the teeth), upper_lip_raise 0.15, jaw 0.06
TH    jaw 0.15, upper_lip_raise 0.1, lip_stretch 0.1, tongue_tip 1 (between the teeth)
DD    jaw 0.18, lip_stretch 0.1, tongue 0.6   kk  jaw 0.22        nn  jaw 0.15, tongue 0.6
SS    jaw 0.07, lip_stretch 0.3, tongue 0.3
CH    lip_funnel 0.5, lip_pucker 0.2, jaw 0.12, upper_lip_raise 0.1, tongue 0.2
RR    lip_funnel 0.35, lip_pucker 0.15, jaw 0.15, tongue 0.15
aa    jaw 0.6, lower_lip_depress 0.15    E   jaw 0.35, lip_stretch 0.35
ih    jaw 0.2, lip_stretch 0.45          oh  jaw 0.45, lip_funnel 0.55
ou    lip_pucker 0.75, lip_funnel 0.35, jaw 0.15
====  =====================================================================================

Vowel targets are scaled by stress (1: x1.2, 2: x1.0, 0: x0.75) and every phoneme's by a small
random factor (log-normal, sd 0.07). Coarticulation follows Cohen and Massaro (1993): phoneme
``i`` has, per articulator group ``g`` (jaw: ``jaw_open``; lips: funnel, pucker, stretch,
upper lip; closure: ``lip_press``, ``lower_lip_depress``; tongue: ``tongue_tip``), a dominance
``D_ig(t) = alpha_ig * exp(-theta_i * max(0, |t - c_i| - h_i))`` around its centre ``c_i``, flat
over its middle half (``h_i`` = a quarter of its length; a silence is flat over all of it), and
``w(t) = sum_i D_ig(t) T_i / sum_i D_ig(t)``. Dominance (alpha jaw, lips, closure; theta in 1/s):
PP and FF (3, 0.8, 5; 30), so closures are reached; vowels (1, 1, 1; 12), ou/oh lips 1.5;
tongue consonants DD TH nn kk SS (0.7, 0.3, 0.4; 18), whose lips take their neighbours' shape
(rounding anticipates /u/ across them), SS and RR lips 0.6 and 0.8, CH lips 1.2; silence
(1, 1, 1; 8). The tongue tip's dominance is 1 but for TH 4, DD and nn 3, SS 2 and CH 1.5
(the consonants that place it). The style then scales ``jaw_open`` by ``articulation * jaw``
and the lip shapes by ``articulation`` (``lip_press`` is left alone so every style closes its
lips), and adds ``spread`` to ``lip_stretch_l/r``, ``smile`` to ``smile_l/r`` (with a slow
+-15 % drift and a per-take left/right asymmetry), ``frown``, ``sneer`` to ``nose_sneer``,
``round`` to ``lip_pucker`` (x0.6) and ``lip_funnel`` (x0.4).

**Eyes.** Blinks are a renewal process (gamma intervals, shape 3, mean ``1 / blink_rate_hz``,
1.5 times as frequent in pauses); each lasts 0.1-0.3 s (longer with drooping lids), closes in 35 %
of it and opens in 65 %, peaks on a frame centre, both eyes together (the right one sometimes a
frame late). The lids rest at ``-0.25 * eyelid`` (wide) or ``0.5 * |eyelid|`` (drooping) of a
blink, lower when looking down, and a blink closes them from there. ``smile`` adds half of itself
to ``eye_squint_l/r``. Brows: ``brow`` > 0 raises, < 0 lowers, ``brow_inner`` raises (x0.5) and
knits (x0.6), and 40 % of primary-stressed vowels get a brow flick of ``brow_emph``. Gaze:
fixations (gamma durations, mean ``1.2 / gaze_jitter`` s), half of them back at the listener,
the others offset by ``gaze_jitter`` x (0.07, 0.04) rad sd (x1.6 in pauses: look-aways),
saccades of 25 ms plus 2.5 ms per degree (at most 0.1 s), a micro-jitter of 0.004 rad, and
``gaze_pitch``.

**Head.** Band-limited noise (Gaussian-filtered white noise at 0.3 s and 1.2 s) per axis, read at
a warped time that runs at ``head_freq`` (0.6 x in pauses), amplitudes rx 1.5, ry 2.5, rz 1.0
degrees and tx 2, ty 1.5, tz 2.5 mm times ``head_amp`` (halved in pauses: idle motion is slower
and smaller); the head follows a quarter of the gaze yaw; ``head_pitch`` is added to rx; and 35 %
of primary-stressed vowels get a nod (rx down 1.5-3 degrees times ``nod``, then a small rebound).

**Ranges.** Weights are clipped to [0, 1], except ``blink_l/r`` in [-0.25, 1] (negative: lids
wider than neutral) and ``lower_lip_depress`` in [-0.6, 1] (negative: lower lip raised, for FF).
Then ``articulation.seal_closures`` raises the jaw at /p b m/ until the lips meet.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from avatar_runtime.render.head import HeadModel
from avatar_runtime.text.frames import sample_frames
from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.timings import TimedPhoneme, phonemes_to_visemes
from avatar_runtime.text.visemes import SIL, VISEMES, arpabet_to_viseme
from training.data.articulation import midline_gap, seal_closures
from training.data.script import write_script
from training.data.styles import StyleTimeline, style_modulation, style_timeline

_S = ("lip_stretch_l", "lip_stretch_r")
MOUTH_TARGETS: dict[str, dict[str, float]] = {
    "sil": {},
    "PP": {"lip_press": 0.85, "jaw_open": 0.03},
    "FF": {"lower_lip_depress": -0.5, "upper_lip_raise": 0.15, "jaw_open": 0.06},
    "TH": {"jaw_open": 0.15, "upper_lip_raise": 0.1, **dict.fromkeys(_S, 0.1), "tongue_tip": 1.0},
    "DD": {"jaw_open": 0.18, **dict.fromkeys(_S, 0.1), "tongue_tip": 0.6},
    "kk": {"jaw_open": 0.22},
    "CH": {"lip_funnel": 0.5, "lip_pucker": 0.2, "jaw_open": 0.12, "upper_lip_raise": 0.1,
           "tongue_tip": 0.2},
    "SS": {"jaw_open": 0.07, **dict.fromkeys(_S, 0.3), "tongue_tip": 0.3},
    "nn": {"jaw_open": 0.15, "tongue_tip": 0.6},
    "RR": {"lip_funnel": 0.35, "lip_pucker": 0.15, "jaw_open": 0.15, "tongue_tip": 0.15},
    "aa": {"jaw_open": 0.6, "lower_lip_depress": 0.15},
    "E": {"jaw_open": 0.35, **dict.fromkeys(_S, 0.35)},
    "ih": {"jaw_open": 0.2, **dict.fromkeys(_S, 0.45)},
    "oh": {"jaw_open": 0.45, "lip_funnel": 0.55},
    "ou": {"lip_pucker": 0.75, "lip_funnel": 0.35, "jaw_open": 0.15},
}
"""Viseme -> mouth target (expression weights) at neutral style; see the module docstring."""

#: Mouth expressions in their articulator group: 0 jaw, 1 lips, 2 closure, 3 tongue tip.
MOUTH_GROUPS: dict[str, int] = {
    "jaw_open": 0, "lip_funnel": 1, "lip_pucker": 1, "lip_stretch_l": 1, "lip_stretch_r": 1,
    "upper_lip_raise": 1, "lip_press": 2, "lower_lip_depress": 2, "tongue_tip": 3,
}  # fmt: skip
#: Viseme -> dominance of the tongue tip (default 1): the dental and alveolar consonants own it.
TONGUE_DOMINANCE: dict[str, float] = {"TH": 4.0, "DD": 3.0, "nn": 3.0, "SS": 2.0, "CH": 1.5}
_VOWEL_DOM = (1.0, 1.0, 1.0, 12.0)
_TONGUE_DOM = (0.7, 0.3, 0.4, 18.0)
DOMINANCE: dict[str, tuple[float, float, float, float]] = {
    "sil": (1.0, 1.0, 1.0, 8.0), "PP": (3.0, 0.8, 5.0, 30.0), "FF": (3.0, 0.8, 5.0, 30.0),
    "TH": _TONGUE_DOM, "DD": _TONGUE_DOM, "kk": _TONGUE_DOM, "nn": _TONGUE_DOM,
    "SS": (0.7, 0.6, 0.4, 18.0), "RR": (0.7, 0.8, 0.4, 18.0), "CH": (0.7, 1.2, 0.4, 18.0),
    "aa": _VOWEL_DOM, "E": _VOWEL_DOM, "ih": _VOWEL_DOM,
    "oh": (1.0, 1.5, 1.0, 12.0), "ou": (1.0, 1.5, 1.0, 12.0),
}  # fmt: skip
"""Viseme -> (alpha jaw, alpha lips, alpha closure, theta 1/s) of the dominance functions."""
STRESS_SCALE = {"1": 1.2, "2": 1.0, "0": 0.75}
"""Vowel stress digit -> scale of the vowel's mouth target."""
#: Weights with a range other than [0, 1].
WEIGHT_RANGES: dict[str, tuple[float, float]] = {
    "blink_l": (-0.25, 1.0), "blink_r": (-0.25, 1.0), "lower_lip_depress": (-0.6, 1.0),
}  # fmt: skip
_DEG = np.pi / 180.0


@dataclass(frozen=True, eq=False)
class Performance:
    """One take of the synthetic actor: what it says and every frame's motion."""

    fps: int
    """Frames per second."""
    sentences: list[str]
    """The script's sentences (the last one may be cut by the take's end)."""
    phonemes: list[TimedPhoneme]
    """The take's timeline: ARPAbet with stress and ``"sil"``, covering [0, T / fps]."""
    visemes: np.ndarray
    """(T,) int64 viseme IDs, ``sample_frames`` of the phonemes (the frontend's rule)."""
    w: np.ndarray
    """(T, E) float32 full expression weights in ``head.expression_names`` order."""
    b: np.ndarray
    """(T, 6) float32 PCA blendshape weights, ``head.expression_to_b(w)``."""
    pose: np.ndarray
    """(T, 6) float32 head pose (rx, ry, rz radians; tx, ty, tz metres), ``render.camera``."""
    gaze: np.ndarray
    """(T, 2) float32 eye yaw and pitch in radians relative to the head (+yaw toward the actor's
    left, +x; +pitch up)."""
    style: StyleTimeline
    """The styles of the take: evaluation only, the builder stores it apart."""
    modulation: dict[str, np.ndarray]
    """The (T,) float32 modulation channels of ``style``: evaluation only, stored apart too."""
    sentence_starts: list[float] = field(default_factory=list)
    """Where each of ``sentences`` begins (s)."""


def _smooth_noise(rng: np.random.Generator, n: int, sigma: float, k: int = 1) -> np.ndarray:
    """(n, k) stationary Gaussian-filtered white noise of unit variance, ``sigma`` in samples."""
    half = max(1, int(np.ceil(3.0 * sigma)))
    x = np.arange(-half, half + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (x / max(sigma, 1e-6)) ** 2)
    kernel /= np.sqrt(np.sum(kernel**2))  # unit output variance
    white = rng.standard_normal((n + 2 * half, k))  # (n + 2 half, k)
    return np.stack([np.convolve(white[:, j], kernel, mode="valid") for j in range(k)], 1)


def _hann(x: np.ndarray, width: int) -> np.ndarray:
    """(T,) moving average of ``x`` under a unit-sum Hann window of ``width`` frames."""
    kernel = np.hanning(width + 2)[1:-1]
    kernel /= kernel.sum()
    half = width // 2
    return np.convolve(np.pad(x, (half, width - 1 - half), mode="edge"), kernel, mode="valid")


def _stress(symbol: str) -> str:
    return symbol[-1] if symbol[-1:].isdigit() else ""


def coarticulate(
    phonemes: list[TimedPhoneme],
    names: tuple[str, ...],
    n_frames: int,
    rng: np.random.Generator,
    *,
    fps: int = 25,
) -> np.ndarray:
    """Neutral-style mouth weights by dominance-function coarticulation (module docstring).

    Args:
        phonemes: the take's timeline (ARPAbet with stress, ``"sil"``).
        names: the expression names (columns of the result).
        n_frames: frames T.
        rng: draws the per-phoneme amplitude variation.
        fps: frames per second.

    Returns:
        (T, E) float64 weights, zero outside the mouth expressions.
    """
    cols = [names.index(n) for n in MOUTH_GROUPS]
    group = np.array(list(MOUTH_GROUPS.values()))  # (M,)
    t = (np.arange(n_frames) + 0.5) / fps  # (T,) frame centres
    num = np.zeros((n_frames, len(cols)))  # (T, M)
    den = np.zeros((n_frames, 4))  # (T, 4): one per articulator group
    jitter = np.exp(0.07 * rng.standard_normal(len(phonemes)))  # (P,)
    for i, p in enumerate(phonemes):
        vis = VISEMES[arpabet_to_viseme(p.phoneme)]
        *alpha, theta = DOMINANCE[vis]
        alpha.append(TONGUE_DOMINANCE.get(vis, 1.0))
        target = np.array([MOUTH_TARGETS[vis].get(n, 0.0) for n in MOUTH_GROUPS])  # (M,)
        target *= STRESS_SCALE.get(_stress(p.phoneme), 1.0) * jitter[i]
        c, length = 0.5 * (p.start_s + p.end_s), p.end_s - p.start_s
        h = 0.5 * length if vis == "sil" else 0.25 * length
        reach = h + np.log(1e4) / theta  # dominance below 1e-4 alpha beyond this
        a = max(0, int(np.floor((c - reach) * fps)))
        b = min(n_frames, int(np.ceil((c + reach) * fps)) + 1)
        if a >= b:
            continue
        dom = np.exp(-theta * np.maximum(0.0, np.abs(t[a:b] - c) - h))  # (n,)
        d = dom[:, None] * np.asarray(alpha)[None, :]  # (n, 4)
        den[a:b] += d
        num[a:b] += d[:, group] * target[None, :]
    w = np.zeros((n_frames, len(names)))  # (T, E)
    w[:, cols] = num / np.maximum(den[:, group], 1e-12)
    return w


def _blinks(
    rng: np.random.Generator, mod: dict[str, np.ndarray], speaking: np.ndarray, fps: int
) -> np.ndarray:
    """(T, 2) blink closure in [0, 1] for the left and right eye."""
    n = speaking.shape[0]
    t_frames = (np.arange(n) + 0.5) / fps  # (T,)
    out = np.zeros((n, 2))  # (T, 2)
    t = 0.0
    while True:
        f = min(int(t * fps), n - 1)
        rate = float(mod["blink_rate_hz"][f]) * (1.5 if speaking[f] < 0.5 else 1.0)
        t += max(0.2, float(rng.gamma(3.0, 1.0 / (3.0 * max(rate, 1e-3)))))
        if t >= n / fps:
            break
        f = min(int(t * fps), n - 1)
        dur = float(rng.uniform(0.1, 0.3)) * (1.0 + 0.5 * max(0.0, -float(mod["eyelid"][f])))
        peak = (round(t * fps + 0.35 * dur * fps - 0.5) + 0.5) / fps  # on a frame centre
        amp = float(rng.uniform(0.9, 1.0))
        lag = 1.0 / fps if rng.random() < 0.1 else 0.0
        for eye, (shift, scale) in enumerate(((0.0, 1.0), (lag, float(rng.uniform(0.93, 1.0))))):
            x = t_frames - peak - shift  # (T,)
            close, open_ = 0.35 * dur, 0.65 * dur
            s = np.where(x < 0, 1.0 + x / close, 1.0 - x / open_).clip(0.0, 1.0)
            out[:, eye] = np.maximum(out[:, eye], amp * scale * s * s * (3.0 - 2.0 * s))
        t = peak + 0.65 * dur
    return out


def _gaze(
    rng: np.random.Generator, mod: dict[str, np.ndarray], speaking: np.ndarray, fps: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(gaze, fixation yaw)``: (T, 2) yaw/pitch in radians and the (T,) fixation yaw alone."""
    n = speaking.shape[0]
    total = n / fps
    times, yaws, pitches = [0.0], [0.0], [0.0]
    t = 0.0
    while t < total:
        f = min(int(t * fps), n - 1)
        jit = max(float(mod["gaze_jitter"][f]), 0.05)
        t += max(0.15, float(rng.gamma(2.0, 1.2 / jit / 2.0)))
        f = min(int(t * fps), n - 1)
        spread = jit * (1.6 if speaking[f] < 0.5 else 1.0) * (0.25 if rng.random() < 0.5 else 1.0)
        yaw = float(np.clip(rng.normal(0.0, 0.07 * spread), -0.35, 0.35))
        pitch = float(np.clip(rng.normal(0.0, 0.04 * spread), -0.25, 0.25))
        step = np.hypot(yaw - yaws[-1], pitch - pitches[-1]) / _DEG
        times += [t, t + min(0.1, 0.025 + 0.0025 * step)]
        yaws += [yaws[-1], yaw]
        pitches += [pitches[-1], pitch]
    tf = (np.arange(n) + 0.5) / fps  # (T,)
    fix = np.stack([np.interp(tf, times, yaws), np.interp(tf, times, pitches)], 1)  # (T, 2)
    micro = 0.004 * _smooth_noise(rng, n, 0.1 * fps, 2)  # (T, 2)
    gaze = fix + micro
    gaze[:, 1] += mod["gaze_pitch"]
    return gaze, fix[:, 0]


def _bumps(t: np.ndarray, centres: np.ndarray, amps: np.ndarray, sigma: float) -> np.ndarray:
    """(T,) sum of Gaussian bumps of ``amps`` (K,) at ``centres`` (K,) seconds."""
    out = np.zeros_like(t)
    reach = 4.0 * sigma
    for c, a in zip(centres.tolist(), amps.tolist(), strict=True):
        lo, hi = np.searchsorted(t, [c - reach, c + reach])
        out[lo:hi] += a * np.exp(-0.5 * ((t[lo:hi] - c) / sigma) ** 2)
    return out


def _head(
    rng: np.random.Generator,
    mod: dict[str, np.ndarray],
    speaking: np.ndarray,
    stressed: np.ndarray,
    fix_yaw: np.ndarray,
    fps: int,
) -> np.ndarray:
    """(T, 6) head pose: noise in warped time, nods on stressed vowels, posture, gaze follow."""
    n = speaking.shape[0]
    tf = (np.arange(n) + 0.5) / fps  # (T,)
    rate = mod["head_freq"].astype(np.float64) * (0.6 + 0.4 * speaking)  # (T,)
    tau = np.concatenate(([0.0], np.cumsum(rate)[:-1])) / fps  # (T,) warped seconds
    m = int(np.ceil(tau[-1] * fps)) + 2
    grid = np.arange(m) / fps  # (m,)
    noise = 0.6 * _smooth_noise(rng, m, 0.3 * fps, 6) + 0.8 * _smooth_noise(rng, m, 1.2 * fps, 6)
    noise = np.stack([np.interp(tau, grid, noise[:, j]) for j in range(6)], 1)  # (T, 6)
    scale = np.array([1.5 * _DEG, 2.5 * _DEG, 1.0 * _DEG, 0.002, 0.0015, 0.0025])  # (6,)
    amp = mod["head_amp"].astype(np.float64) * (0.5 + 0.5 * speaking)  # (T,)
    pose = noise * scale[None, :] * amp[:, None]  # (T, 6)
    pose[:, 1] += 0.25 * _hann(fix_yaw, max(1, round(0.3 * fps)))
    pose[:, 0] += mod["head_pitch"]
    nods = stressed[rng.random(stressed.size) < 0.35] + 0.04  # (K,) seconds
    frames = np.minimum((nods * fps).astype(np.int64), n - 1)
    a = rng.uniform(1.5, 3.0, nods.size) * _DEG * mod["nod"][frames]  # (K,)
    pose[:, 0] += _bumps(tf, nods, a, 0.09) - _bumps(tf, nods + 0.2, 0.3 * a, 0.12)
    return pose


def perform_take(
    head: HeadModel,
    frontend: TextFrontend,
    n_frames: int,
    rng: np.random.Generator,
    *,
    fps: int = 25,
    force_style: tuple[str, float] | None = None,
    whole_sentences: bool = False,
    style_values: dict[str, dict[str, float]] | None = None,
    sentences: list[str] | None = None,
) -> Performance:
    """Perform one take: styles, script, and every frame's expression weights, gaze and pose.

    Args:
        head: the head whose ``expression_names`` the weights follow (and whose PCA gives b).
        frontend: the text frontend that times the script.
        n_frames: frames T.
        rng: the only source of randomness (split into independent streams per part).
        fps: frames per second.
        force_style: ``(name, intensity)`` for one style over the whole take (tests, figures).
        whole_sentences: no sentence cut at the take's end (``write_script``).
        style_values: the style table (``style_modulation``; default ``STYLE_VALUES``).
        sentences: say these instead of drawn ones (``write_script``).

    Returns:
        The ``Performance``.

    Raises:
        ValueError: the head lacks an expression the actor uses, or bad sizes.
    """
    names = head.expression_names
    used = set(MOUTH_GROUPS) | {
        "smile_l", "smile_r", "frown_l", "frown_r", "nose_sneer", "blink_l", "blink_r",
        "eye_squint_l", "eye_squint_r", "brow_raise", "brow_lower",
    }  # fmt: skip
    missing = sorted(used - set(names))
    if missing:
        raise ValueError(f"the head lacks the expressions {', '.join(missing)}")
    r_style, r_script, r_mouth, r_face, r_eyes, r_gaze, r_head = rng.spawn(7)
    timeline = style_timeline(n_frames, r_style, fps=fps, force_style=force_style)
    mod = style_modulation(timeline, fps=fps, values=style_values)
    script = write_script(
        n_frames, r_script, frontend, lambda s: float(mod["rate"][min(int(s * fps), n_frames - 1)]),
        fps=fps, whole_sentences=whole_sentences, sentences=sentences,
    )  # fmt: skip
    timed = phonemes_to_visemes(script.phonemes, max_duration_s=script.duration_s)
    visemes = sample_frames(timed, fps=fps, duration_s=script.duration_s,
                            max_duration_s=script.duration_s)  # fmt: skip
    speaking = _hann((visemes != SIL).astype(np.float64), max(1, round(0.6 * fps)))  # (T,)
    stressed = np.array([p.start_s for p in script.phonemes if _stress(p.phoneme) == "1"])

    w = coarticulate(script.phonemes, names, n_frames, r_mouth, fps=fps)  # (T, E)
    col = {n: k for k, n in enumerate(names)}
    art = mod["articulation"].astype(np.float64)  # (T,)
    w[:, col["jaw_open"]] *= art * mod["jaw"]
    for n in ("lip_funnel", "lip_pucker", *_S, "upper_lip_raise", "lower_lip_depress"):
        w[:, col[n]] *= art
    drift = 1.0 + 0.15 * _smooth_noise(r_face, n_frames, 1.5 * fps, 2)  # (T, 2)
    side = 1.0 + np.array([0.06, -0.06]) * float(r_face.uniform(-1.0, 1.0))  # (2,)
    smile = mod["smile"][:, None] * drift * side[None, :]  # (T, 2)
    for k, s in enumerate(("_l", "_r")):
        w[:, col["smile" + s]] += smile[:, k]
        w[:, col["frown" + s]] += mod["frown"] * drift[:, 1 - k]
        w[:, col["lip_stretch" + s]] += mod["spread"]
        w[:, col["eye_squint" + s]] += 0.5 * smile[:, k]
    w[:, col["lip_pucker"]] += 0.6 * mod["round"]
    w[:, col["lip_funnel"]] += 0.4 * mod["round"]
    w[:, col["nose_sneer"]] += mod["sneer"]

    gaze, fix_yaw = _gaze(r_gaze, mod, speaking, fps)  # (T, 2), (T,)
    lid = np.where(mod["eyelid"] > 0, -0.25, -0.5) * mod["eyelid"]  # (T,) rest of the lids
    lid += 0.6 * np.clip(-gaze[:, 1], 0.0, 0.3)  # looking down lowers the lids
    blink = _blinks(r_eyes, mod, speaking, fps)  # (T, 2)
    w[:, col["blink_l"]] = lid + (1.0 - lid) * blink[:, 0]
    w[:, col["blink_r"]] = lid + (1.0 - lid) * blink[:, 1]
    flicks = stressed[r_eyes.random(stressed.size) < 0.4] + 0.05  # (K,)
    frames = np.minimum((flicks * fps).astype(np.int64), n_frames - 1)
    amps = mod["brow_emph"][frames] * r_eyes.uniform(0.6, 1.0, flicks.size)  # (K,)
    flick = _bumps((np.arange(n_frames) + 0.5) / fps, flicks, amps, 0.1)  # (T,)
    brow = mod["brow"] + flick
    w[:, col["brow_raise"]] = np.maximum(brow, 0.0) + 0.5 * mod["brow_inner"]
    w[:, col["brow_lower"]] = np.maximum(-brow, 0.0) + 0.6 * mod["brow_inner"]

    lo = np.array([WEIGHT_RANGES.get(n, (0.0, 1.0))[0] for n in names])  # (E,)
    hi = np.array([WEIGHT_RANGES.get(n, (0.0, 1.0))[1] for n in names])  # (E,)
    w = seal_closures(np.clip(w, lo, hi), names, midline_gap(head)).astype(np.float32)
    pose = _head(r_head, mod, speaking, stressed, fix_yaw, fps).astype(np.float32)
    return Performance(
        fps=fps, sentences=script.sentences, phonemes=script.phonemes, visemes=visemes,
        w=w, b=head.expression_to_b(w).astype(np.float32), pose=pose,
        gaze=gaze.astype(np.float32), style=timeline, modulation=mod,
        sentence_starts=script.starts,
    )  # fmt: skip
