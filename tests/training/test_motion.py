"""The actor's performance: shapes, determinism, coarticulation, and what each style moves."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from avatar_runtime.text.durations import speech_rate
from avatar_runtime.text.frames import sample_frames
from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.timings import phonemes_to_visemes
from avatar_runtime.text.visemes import VISEMES
from training.data.motion import WEIGHT_RANGES, Performance, perform_take
from training.data.styles import STYLES

FPS = 25
STYLE_FRAMES = 2500  # 100 s per forced style: enough for rates and blink counts


@pytest.fixture(scope="module")
def frontend() -> TextFrontend:
    return TextFrontend()


@pytest.fixture(scope="module")
def take(head, frontend) -> Performance:
    return perform_take(head, frontend, 750, np.random.default_rng(11), fps=FPS)


@pytest.fixture(scope="module")
def styled(head, frontend) -> dict[str, Performance]:
    return {
        s: perform_take(
            head, frontend, STYLE_FRAMES, np.random.default_rng(5), force_style=(s, 1.0)
        )
        for s in STYLES
    }


def _col(head, name: str) -> int:
    return head.expression_names.index(name)


def _mean(perf: Performance, head, name: str, mask: np.ndarray | None = None) -> float:
    x = perf.w[:, _col(head, name)]
    return float(x[mask].mean() if mask is not None else x.mean())


def _blinks(perf: Performance, head) -> int:
    x = perf.w[:, _col(head, "blink_l")]
    return int(np.sum((x[1:] > 0.7) & (x[:-1] <= 0.7)))


def test_shapes_dtypes_and_ranges(take: Performance, head) -> None:
    t, e = 750, len(head.expression_names)
    assert take.fps == FPS
    assert take.w.shape == (t, e) and take.w.dtype == np.float32
    assert take.b.shape == (t, 6) and take.b.dtype == np.float32
    assert take.pose.shape == (t, 6) and take.pose.dtype == np.float32
    assert take.gaze.shape == (t, 2) and take.gaze.dtype == np.float32
    assert take.visemes.shape == (t,) and take.visemes.dtype == np.int64
    assert take.style.n_frames == t
    assert all(v.shape == (t,) and v.dtype == np.float32 for v in take.modulation.values())
    for k, name in enumerate(head.expression_names):
        lo, hi = WEIGHT_RANGES.get(name, (0.0, 1.0))
        assert lo <= take.w[:, k].min() and take.w[:, k].max() <= hi, name
    np.testing.assert_allclose(take.b, head.expression_to_b(take.w), rtol=1e-5, atol=1e-6)
    for arr in (take.w, take.b, take.pose, take.gaze):
        assert np.all(np.isfinite(arr))
    assert np.abs(take.pose[:, :3]).max() < np.radians(15)  # a few degrees
    assert np.abs(take.pose[:, 3:]).max() < 0.02  # millimetres
    assert np.abs(take.gaze).max() < 0.6
    assert take.sentences and take.phonemes[-1].end_s == t / FPS


def test_same_seed_same_bytes_other_seed_differs(take: Performance, head, frontend) -> None:
    again = perform_take(head, frontend, 750, np.random.default_rng(11), fps=FPS)
    other = perform_take(head, frontend, 750, np.random.default_rng(12), fps=FPS)
    for name in ("visemes", "w", "b", "pose", "gaze"):
        assert getattr(take, name).tobytes() == getattr(again, name).tobytes(), name
        assert getattr(take, name).tobytes() != getattr(other, name).tobytes(), name
    assert take.sentences == again.sentences and take.phonemes == again.phonemes
    assert take.style.labels.tobytes() == again.style.labels.tobytes()
    assert all(
        take.modulation[k].tobytes() == again.modulation[k].tobytes() for k in take.modulation
    )


def test_style_changes_within_a_take(take: Performance) -> None:
    assert len(take.style.segments()) >= 2
    assert len(np.unique(take.style.labels)) >= 2


def test_visemes_follow_the_frontend_rule(take: Performance) -> None:
    duration = len(take.visemes) / FPS
    timed = phonemes_to_visemes(take.phonemes, max_duration_s=duration)
    expected = sample_frames(timed, fps=FPS, duration_s=duration, max_duration_s=duration)
    assert np.array_equal(take.visemes, expected)


def test_lips_close_on_bilabials(styled: dict[str, Performance], head) -> None:
    for style, perf in styled.items():
        pp = perf.visemes == VISEMES.index("PP")
        vowel = np.isin(perf.visemes, [VISEMES.index(v) for v in ("aa", "E", "oh")])
        assert _mean(perf, head, "lip_press", pp) > 0.5, style
        assert _mean(perf, head, "lip_press", vowel) < 0.2, style
        assert _mean(perf, head, "jaw_open", pp) < 0.5 * _mean(perf, head, "jaw_open", vowel)
        ff = perf.visemes == VISEMES.index("FF")
        assert _mean(perf, head, "lower_lip_depress", ff) < -0.2, style  # lower lip up
        ou = perf.visemes == VISEMES.index("ou")
        assert _mean(perf, head, "lip_pucker", ou) > 2 * _mean(perf, head, "lip_pucker", vowel)


def test_silence_keeps_the_mouth_at_rest(styled: dict[str, Performance], head) -> None:
    perf = styled["neutral"]
    sil = perf.visemes == 0
    far = sil.copy()
    for shift in range(1, 4):  # at least 3 frames from any speech
        far[shift:] &= sil[:-shift]
        far[:-shift] &= sil[shift:]
    assert far.sum() > 100
    for name in ("jaw_open", "lip_funnel", "lip_pucker", "lip_stretch_l", "lip_press"):
        assert _mean(perf, head, name, far) < 0.05, name
        assert _mean(perf, head, name, far) < 0.5 * _mean(perf, head, name, ~sil) + 1e-3


def test_stressed_vowels_open_more(styled: dict[str, Performance], head) -> None:
    perf = styled["neutral"]
    frames = (np.arange(len(perf.visemes)) + 0.5) / FPS
    jaw = perf.w[:, _col(head, "jaw_open")]
    by_stress: dict[str, list[float]] = {"0": [], "1": []}
    for p in perf.phonemes:
        if p.phoneme[:-1] in ("AA", "AE", "AH") and p.phoneme[-1] in by_stress:
            inside = (frames >= p.start_s) & (frames < p.end_s)
            if inside.any():
                by_stress[p.phoneme[-1]].append(float(jaw[inside].max()))
    assert np.mean(by_stress["1"]) > 1.2 * np.mean(by_stress["0"])


def test_each_style_moves_its_statistics(styled: dict[str, Performance], head) -> None:
    n, h, a, s = (styled[k] for k in ("neutral", "happy", "angry", "sad"))

    def speech(p: Performance) -> np.ndarray:
        return p.visemes != 0

    def head_energy(p: Performance) -> float:
        return float(np.mean((np.diff(p.pose[:, :3], axis=0) * FPS) ** 2))

    def gaze_energy(p: Performance) -> float:
        return float(np.mean((np.diff(p.gaze, axis=0) * FPS) ** 2))

    # mouth
    assert _mean(h, head, "smile_l") > _mean(n, head, "smile_l") + 0.3
    assert _mean(h, head, "smile_r") > _mean(n, head, "smile_r") + 0.3
    assert _mean(a, head, "frown_l") > _mean(n, head, "frown_l") + 0.2
    assert _mean(a, head, "nose_sneer") > _mean(n, head, "nose_sneer") + 0.1
    assert _mean(h, head, "lip_stretch_l", ~speech(h)) > _mean(n, head, "lip_stretch_l", ~speech(n))
    assert _mean(s, head, "lip_pucker", ~speech(s)) > _mean(n, head, "lip_pucker", ~speech(n))
    jaw = {k: _mean(p, head, "jaw_open", speech(p)) for k, p in styled.items()}
    assert jaw["angry"] > jaw["neutral"] > jaw["sad"]
    assert jaw["angry"] > 1.3 * jaw["sad"]
    # speaking rate
    rate = {k: speech_rate(p.phonemes) for k, p in styled.items()}
    assert rate["sad"] < rate["neutral"] < rate["angry"]
    assert rate["neutral"] < rate["happy"]
    # eyes
    assert _blinks(s, head) < _blinks(n, head)
    assert _blinks(a, head) < _blinks(h, head)
    assert _mean(s, head, "blink_l") > _mean(n, head, "blink_l") + 0.1  # drooping lids
    assert _mean(a, head, "blink_l") < _mean(n, head, "blink_l")  # wide open
    assert _mean(h, head, "brow_raise") > _mean(n, head, "brow_raise") + 0.2
    assert _mean(a, head, "brow_lower") > _mean(n, head, "brow_lower") + 0.4
    assert _mean(h, head, "eye_squint_l") > _mean(n, head, "eye_squint_l") + 0.1
    assert float(s.gaze[:, 1].mean()) < float(n.gaze[:, 1].mean()) - 0.05  # looks down
    assert gaze_energy(h) > gaze_energy(a)
    # head
    energy = {k: head_energy(p) for k, p in styled.items()}
    assert energy["angry"] > 2 * energy["neutral"] > 2 * energy["sad"]
    assert float(s.pose[:, 0].mean()) > float(n.pose[:, 0].mean()) + 0.03  # chin down


def test_every_blink_closes_the_eyes(styled: dict[str, Performance], head) -> None:
    for style, perf in styled.items():
        x = perf.w[:, _col(head, "blink_l")]
        y = perf.w[:, _col(head, "blink_r")]
        rate = _blinks(perf, head) / (STYLE_FRAMES / FPS)
        assert 0.1 < rate < 0.7, style
        assert x.max() > 0.9 and y.max() > 0.9
        assert np.corrcoef(x, y)[0, 1] > 0.8  # both eyes together, mostly


def test_head_nods_on_stressed_syllables_and_idles_in_pauses(
    styled: dict[str, Performance],
) -> None:
    def nod_lift(perf: Performance) -> float:
        """Mean rx just after a stressed vowel's onset, above the rx around it."""
        rx = perf.pose[:, 0].astype(np.float64)
        onsets = [p.start_s for p in perf.phonemes if p.phoneme.endswith("1")]
        frames = np.array([round(t * FPS) for t in onsets])
        frames = frames[(frames > 10) & (frames < len(rx) - 10)]
        return float(np.mean(rx[frames + 1] - 0.5 * (rx[frames - 8] + rx[frames + 10])))

    assert nod_lift(styled["angry"]) > np.radians(0.25)
    assert nod_lift(styled["neutral"]) > nod_lift(styled["sad"]) > 0
    perf = styled["angry"]
    vel = np.sum(np.diff(perf.pose[:, :3], axis=0) ** 2, axis=1)  # (T-1,)
    sil = perf.visemes[1:] == 0
    assert vel[sil].mean() < vel[~sil].mean()


def test_no_torch_import() -> None:
    code = "import sys, training.data.motion; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("n", [1, 3, 40])
def test_tiny_takes(head, frontend, n: int) -> None:
    perf = perform_take(head, frontend, n, np.random.default_rng(n))
    assert perf.w.shape[0] == perf.b.shape[0] == perf.pose.shape[0] == perf.gaze.shape[0] == n
    assert perf.visemes.shape == perf.style.labels.shape == (n,)
    assert perf.phonemes[-1].end_s == n / FPS


def test_the_tongue_tip_rises_for_dental_and_alveolar_sounds(styled, head) -> None:
    perf = styled["neutral"]
    tip = perf.w[:, _col(head, "tongue_tip")]
    at = lambda *v: tip[np.isin(perf.visemes, [VISEMES.index(x) for x in v])]  # noqa: E731
    assert at("TH").mean() > 0.6 and at("DD", "nn").mean() > 0.35  # between, behind the teeth
    assert at("aa", "oh", "ou", "PP").mean() < 0.5 * at("DD", "nn").mean()
    assert np.abs(np.diff(tip)).max() < 0.5  # coarticulated: no jumps
