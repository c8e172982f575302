"""Hidden speaking styles: timelines (segments, determinism) and their modulation channels."""

from __future__ import annotations

import numpy as np
import pytest

from training.data.styles import (
    INTENSITY_RANGE,
    MODULATION_CHANNELS,
    NEUTRAL_VALUES,
    STYLE_VALUES,
    STYLES,
    StyleTimeline,
    style_modulation,
    style_timeline,
)

FPS = 25
REQUIRED = (
    "articulation", "smile", "frown", "spread", "round", "jaw", "rate", "blink_rate_hz",
    "eyelid", "brow", "gaze_jitter", "head_amp", "head_freq", "nod",
)  # fmt: skip


def test_style_set_starts_with_the_four_agreed_styles() -> None:
    assert STYLES[:4] == ("neutral", "happy", "angry", "sad")
    assert set(STYLE_VALUES) == set(STYLES)
    for values in STYLE_VALUES.values():
        assert set(values) <= set(NEUTRAL_VALUES)


def test_timeline_is_deterministic_per_seed() -> None:
    a = style_timeline(3000, np.random.default_rng(7))
    b = style_timeline(3000, np.random.default_rng(7))
    c = style_timeline(3000, np.random.default_rng(8))
    assert a.labels.tobytes() == b.labels.tobytes()
    assert a.intensity.tobytes() == b.intensity.tobytes()
    assert a.labels.tobytes() != c.labels.tobytes()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_segments_have_the_drawn_lengths_and_change_style(seed: int) -> None:
    lo, hi = 3.0, 8.0
    tl = style_timeline(4000, np.random.default_rng(seed), fps=FPS, segment_s=(lo, hi))
    assert tl.labels.shape == tl.intensity.shape == (4000,)
    assert tl.labels.dtype == np.int64 and tl.intensity.dtype == np.float32
    segs = tl.segments()
    assert len(segs) >= 4000 / (hi * FPS)  # the style changes within the take
    assert segs[0][0] == 0 and segs[-1][1] == 4000
    for (a, b, label, _value), nxt in zip(segs[:-1], segs[1:], strict=True):
        assert round(lo * FPS) <= b - a <= round(hi * FPS)
        assert nxt[2] != label  # consecutive segments differ in style
    assert segs[-1][1] - segs[-1][0] <= round(hi * FPS)  # the last one may be cut
    for _a, _b, label, value in segs:
        if STYLES[label] == "neutral":
            assert value == 0.0
        else:
            assert INTENSITY_RANGE[0] <= value <= INTENSITY_RANGE[1]
    assert len({s[2] for s in segs}) >= 3


def test_forced_style_covers_the_take() -> None:
    tl = style_timeline(100, np.random.default_rng(0), force_style=("sad", 0.7))
    assert np.all(tl.labels == STYLES.index("sad"))
    assert np.allclose(tl.intensity, 0.7)
    neutral = style_timeline(100, np.random.default_rng(0), force_style=("neutral", 0.9))
    assert np.all(neutral.intensity == 0.0)
    with pytest.raises(ValueError, match="unknown style"):
        style_timeline(10, np.random.default_rng(0), force_style=("bored", 1.0))
    with pytest.raises(ValueError, match="intensity"):
        style_timeline(10, np.random.default_rng(0), force_style=("happy", 1.5))


def test_bad_arguments_are_refused() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="n_frames"):
        style_timeline(0, rng)
    with pytest.raises(ValueError, match="segment_s"):
        style_timeline(10, rng, segment_s=(5.0, 2.0))
    with pytest.raises(ValueError, match="labels"):
        StyleTimeline(np.zeros(3, np.int32), np.zeros(3, np.float32))


def test_modulation_channels_shapes_and_reference_values() -> None:
    tl = style_timeline(500, np.random.default_rng(3))
    mod = style_modulation(tl)
    assert set(REQUIRED) <= set(mod)
    assert tuple(mod) == MODULATION_CHANNELS
    for values in mod.values():
        assert values.shape == (500,) and values.dtype == np.float32
        assert np.all(np.isfinite(values))
    neutral = style_modulation(
        style_timeline(50, np.random.default_rng(0), force_style=("neutral", 1))
    )
    for name, values in neutral.items():
        assert np.allclose(values, NEUTRAL_VALUES[name])


@pytest.mark.parametrize("style", STYLES[1:])
def test_modulation_moves_toward_the_style_by_intensity(style: str) -> None:
    for intensity in (1.0, 0.5):
        tl = style_timeline(50, np.random.default_rng(0), force_style=(style, intensity))
        mod = style_modulation(tl)
        for name, values in mod.items():
            neutral = NEUTRAL_VALUES[name]
            want = neutral + intensity * (STYLE_VALUES[style].get(name, neutral) - neutral)
            assert np.allclose(values, want, atol=1e-6), name


def test_each_style_changes_mouth_rate_eyes_and_head() -> None:
    groups = {
        "mouth": ("articulation", "smile", "frown", "spread", "round", "jaw"),
        "rate": ("rate",),
        "eyes": ("blink_rate_hz", "eyelid", "brow", "gaze_jitter"),
        "head": ("head_amp", "head_freq", "nod"),
    }
    for style in STYLES[1:]:
        for group, names in groups.items():
            assert any(
                abs(STYLE_VALUES[style].get(n, NEUTRAL_VALUES[n]) - NEUTRAL_VALUES[n]) > 0.05
                for n in names
            ), (style, group)


def test_modulation_blends_across_segment_boundaries() -> None:
    labels = np.array([1] * 100 + [2] * 100, dtype=np.int64)  # happy then angry
    intensity = np.ones(200, dtype=np.float32)
    mod = style_modulation(StyleTimeline(labels, intensity), fps=FPS, blend_s=0.5)
    smile, frown = mod["smile"], mod["frown"]
    happy, angry = STYLE_VALUES["happy"]["smile"], STYLE_VALUES["angry"]["frown"]
    assert smile[80] == pytest.approx(happy) and frown[80] == pytest.approx(0.0)
    assert smile[120] == pytest.approx(0.0, abs=1e-6) and frown[120] == pytest.approx(angry)
    assert 0.15 * happy < smile[100] < 0.85 * happy  # mid-blend
    assert 0.15 * angry < frown[100] < 0.85 * angry
    assert np.all(np.diff(smile) <= 1e-7) and np.all(np.diff(frown) >= -1e-7)  # monotone
    hard = style_modulation(StyleTimeline(labels, intensity), fps=FPS, blend_s=0.0)
    assert hard["smile"][99] == pytest.approx(happy) and hard["smile"][100] == 0.0
