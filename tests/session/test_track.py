"""The session timeline on the parameters alone (no GL, no clock): frame counts, the mouth, styles,
idle, blends at every switch, interrupts, and chunked parity with the whole-utterance models."""

from __future__ import annotations

import numpy as np
import pytest

from avatar_runtime.session.track import BLEND_FRAMES, IDLE_FRAMES, Track
from avatar_runtime.session.utterance import Utterance, resolve_timeline
from avatar_runtime.text.frontend import TextFrontend

TEXT = "Hello, how are you doing today? I am fine, thank you."


@pytest.fixture(scope="module")
def timeline():
    return resolve_timeline(Utterance(text=TEXT), TextFrontend())


def _track(animator, motion, z, seed=0) -> Track:
    return Track(animator, z, motion=motion, seed=seed)


def _play(track: Track, n: int):
    frames = track.advance(n)
    return frames, np.stack([f.params for f in frames])


def test_utterance_frame_count_is_its_duration(animator, motion, presets, timeline) -> None:
    track = _track(animator, motion, presets["neutral"])
    track.enqueue("u1", timeline, presets["neutral"][None], [0.0])
    frames, _ = _play(track, len(timeline.visemes) + 40)
    shown = [f for f in frames if f.uid == "u1"]
    assert len(shown) == round(timeline.duration_s * 25)
    events = [(e, f.index) for f in frames for e in f.events]
    assert events == [(("started", "u1"), shown[0].index), (("ended", "u1"), shown[-1].index + 1)]


def test_mouth_follows_visemes_and_stays_closed_in_silence(animator, motion, presets, timeline,
                                                           jaw) -> None:
    track = _track(animator, motion, presets["neutral"])
    _, idle = _play(track, 100)
    track.enqueue("u1", timeline, presets["neutral"][None], [0.0])
    frames, params = _play(track, len(timeline.visemes))
    opening = jaw(params)
    speaking = np.array([f.viseme != 0 for f in frames])
    assert jaw(idle).max() < 0.08  # closed while idle
    assert opening[speaking].max() > 0.3  # opens on the vowels
    assert np.corrcoef(opening, speaking)[0, 1] > 0.4
    # the mouth part moves with the visemes; idle's mouth barely moves
    assert np.abs(np.diff(params[:, :256], axis=0)).mean() > 5 * np.abs(
        np.diff(idle[:, :256], axis=0)).mean()


def test_idle_keeps_eyes_and_head_moving(animator, motion, presets) -> None:
    _, idle = _play(_track(animator, motion, presets["neutral"]), 500)
    _, still = _play(Track(animator, presets["neutral"], motion=None), 500)
    moving = lambda x, part: np.abs(np.diff(x[:, part], axis=0)).mean()  # noqa: E731
    eyes, pose = slice(256, 512), slice(512, 518)
    assert moving(idle, eyes) > 3 * moving(still[50:-50], eyes)
    assert moving(idle, pose) > 3 * moving(still[50:-50], pose)
    assert idle[:, pose].std(axis=0)[:3].max() > 0.005  # rotation, radians


def test_presets_give_measurably_different_motion(animator, presets, timeline) -> None:
    out = {}
    for name in ("neutral", "angry", "sad"):
        track = Track(animator, presets[name], motion=None)
        track.play_now("u", timeline, presets[name][None], [0.0])
        out[name] = _play(track, len(timeline.visemes))[1]
    again = Track(animator, presets["neutral"], motion=None)
    again.play_now("u", timeline, presets["neutral"][None], [0.0])
    np.testing.assert_array_equal(_play(again, len(timeline.visemes))[1], out["neutral"])
    for other in ("angry", "sad"):
        gap = np.abs(out[other] - out["neutral"]).mean(axis=0)
        assert gap[:256].mean() > 0.05 and gap[512:515].mean() > 1e-3, other


def _max_jump(params: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(params, axis=0), axis=1).max())


def test_switches_blend_without_jumps(animator, motion, presets, timeline) -> None:
    track = _track(animator, motion, presets["neutral"], seed=4)
    _play(track, 60)
    track.enqueue("u1", timeline, presets["happy"][None], [0.0])
    frames, params = _play(track, len(timeline.visemes) + 60)
    start = next(i for i, f in enumerate(frames) if f.uid == "u1")
    end = max(i for i, f in enumerate(frames) if f.uid == "u1") + 1
    normal = _max_jump(params[start + BLEND_FRAMES : end - 2])  # inside the utterance
    assert _max_jump(params[max(start - 3, 0) : start + BLEND_FRAMES + 2]) <= normal
    assert _max_jump(params[end - 2 : end + BLEND_FRAMES + 2]) <= normal


def test_interrupt_stops_at_once_and_settles(animator, motion, presets, timeline, jaw) -> None:
    track = _track(animator, motion, presets["neutral"], seed=2)
    track.enqueue("u1", timeline, presets["neutral"][None], [0.0])
    track.enqueue("u2", timeline, presets["neutral"][None], [0.0])
    frames, params = _play(track, 20)
    # interrupt where the mouth is open
    while jaw(params[-1:])[0] < 0.2:
        more, p = _play(track, 1)
        frames, params = frames + more, np.concatenate([params, p])
    assert track.interrupt("u1") == ["u1"]
    after, p_after = _play(track, 2 * BLEND_FRAMES)
    assert all(f.uid == "u2" for f in after)  # the queued one goes on
    assert track.interrupt() == ["u2"]
    settle, p_settle = _play(track, 40)
    assert all(f.uid is None for f in settle)
    assert ("interrupted", "u2") in settle[0].events
    assert jaw(p_settle[-5:]).max() < 0.08
    both = np.concatenate([params[-5:], p_after, p_settle])
    normal = _max_jump(params[BLEND_FRAMES:])
    assert _max_jump(both) <= 1.5 * normal
    assert not track.busy


def test_session_animation_equals_the_whole_utterance(animator, motion, presets,
                                                      timeline) -> None:
    """Chunked animation through the track = one pass of each model over the utterance."""
    z = presets["sad"]
    track = _track(animator, motion, z, seed=9)
    track.play_now("u", timeline, z[None], [0.0])
    clip = track.current.clip
    _, chunked = _play(track, len(timeline.visemes))
    whole = animator.whole(timeline.visemes, z, clip.motion)
    np.testing.assert_allclose(chunked, whole, atol=2e-4)


def test_style_keyframes_blend_over_time(animator, presets, timeline) -> None:
    a, b = presets["neutral"], presets["angry"]
    end = timeline.duration_s
    track = Track(animator, a, motion=None)
    track.play_now("u", timeline, np.stack([a, b]), [0.0, end])
    _, blended = _play(track, len(timeline.visemes))
    ends = {}
    for name, z in (("a", a), ("b", b)):
        t = Track(animator, z, motion=None)
        t.play_now("u", timeline, z[None], [0.0])
        ends[name] = _play(t, len(timeline.visemes))[1]
    np.testing.assert_allclose(blended[0], ends["a"][0], atol=1e-5)
    n = len(blended)
    w = np.arange(n) / 25 / end
    np.testing.assert_allclose(blended, (1 - w)[:, None] * ends["a"] + w[:, None] * ends["b"],
                               atol=1e-4)


def test_idle_renews_itself_with_a_blend(animator, motion, presets) -> None:
    track = _track(animator, motion, presets["neutral"])
    _play(track, IDLE_FRAMES - 3)
    _, params = _play(track, 3 + BLEND_FRAMES + 3)
    assert _max_jump(params) < 2.0


def test_set_style_blends_idle_into_the_new_style(animator, motion, presets) -> None:
    track = _track(animator, motion, presets["neutral"])
    _, before = _play(track, 30)
    track.set_style(presets["sad"])
    _, after = _play(track, 30)
    np.testing.assert_array_equal(track.style, presets["sad"])
    assert _max_jump(np.concatenate([before[-3:], after[: BLEND_FRAMES + 3]])) < 2.0
