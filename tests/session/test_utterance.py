"""The utterance and style models (the runtime's input boundary) and timeline resolution."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from avatar_runtime.errors import TextError, TimingError
from avatar_runtime.session.utterance import LEAD_S, TRAIL_S, Style, Utterance, resolve_timeline
from avatar_runtime.text.frames import frame_count
from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.timings import DEFAULT_LAST_S

DATA = Path(__file__).resolve().parents[1] / "data" / "timings"
PAD = frame_count(LEAD_S) + frame_count(TRAIL_S)


@pytest.fixture(scope="module")
def frontend() -> TextFrontend:
    return TextFrontend()


def test_style_shorthands() -> None:
    assert Style.model_validate("happy").preset == "happy"
    assert Style.model_validate([0.1, -0.2]).point == (0.1, -0.2)
    assert len(Style.model_validate([0.0] * 128).z_style) == 128
    keys = Style.model_validate({"keyframes": [{"t_s": 0, "preset": "a"},
                                               {"t_s": 1.5, "point": [0, 1]}]})
    assert [t for t, _ in keys.values()] == [0.0, 1.5]


@pytest.mark.parametrize("bad", [
    {}, {"preset": "a", "point": [0, 0]}, [0.0] * 5, {"z_style": [float("nan")] + [0.0] * 127},
    {"keyframes": []}, {"keyframes": [{"t_s": 2, "preset": "a"}, {"t_s": 1, "preset": "b"}]},
    {"keyframes": [{"t_s": -1, "preset": "a"}]}, {"preset": "a", "extra": 1},
])
def test_bad_styles_are_refused(bad) -> None:
    with pytest.raises(ValidationError):
        Style.model_validate(bad)


@pytest.mark.parametrize("bad", [
    {}, {"text": "a", "visemes": []}, {"phonemes": [], "textgrid": "x"}, {"text": ""},
    {"visemes": [], "tts": True}, {"text": "hi", "rate": 9}, {"text": "hi", "unknown": 1},
])
def test_bad_utterances_are_refused(bad) -> None:
    with pytest.raises(ValidationError):
        Utterance.model_validate(bad)


def test_text_becomes_frames_with_silence_around(frontend) -> None:
    tl = resolve_timeline(Utterance.model_validate("Hello there."), frontend)
    speech = frontend.run("Hello there.")
    assert len(tl.visemes) == len(speech.visemes) + PAD
    assert tl.visemes[: frame_count(LEAD_S)].max() == 0 and tl.visemes[-3:].max() == 0
    assert tl.speech_start == frame_count(LEAD_S) and tl.speech is None


def test_every_timing_format_resolves(frontend) -> None:
    phonemes = [{"phoneme": "HH", "start_s": 0.0, "end_s": 0.1},
                {"phoneme": "AY1", "start_s": 0.1, "end_s": 0.4}]
    visemes = [{"viseme": "PP", "start_s": 0.0, "end_s": 0.2},
               {"viseme": "aa", "start_s": 0.2, "end_s": 0.4}]
    polly = '{"time":0,"type":"viseme","value":"p"}\n{"time":200,"type":"viseme","value":"a"}'
    azure = [{"viseme_id": 21, "audio_offset": 0}, {"viseme_id": 2, "audio_offset": 2_000_000}]
    start_only = frame_count(0.2 + DEFAULT_LAST_S)  # the last mark lasts DEFAULT_LAST_S
    for utt, frames in (({"phonemes": phonemes}, 10), ({"visemes": visemes}, 10),
                        ({"polly_marks": polly}, start_only), ({"azure_visemes": azure},
                                                               start_only)):
        tl = resolve_timeline(Utterance.model_validate(utt), frontend)
        assert len(tl.visemes) == frames + PAD, utt
        assert np.count_nonzero(tl.visemes) >= 5
    grids = sorted(DATA.glob("*.TextGrid"))
    assert grids
    tl = resolve_timeline(Utterance(textgrid=grids[0].read_text(encoding="utf-8",
                                                                errors="replace")), frontend)
    assert len(tl.visemes) > PAD


def test_bad_timings_name_the_problem(frontend) -> None:
    with pytest.raises(TimingError, match="phoneme 1"):
        resolve_timeline(Utterance(phonemes=[{"phoneme": "HH", "start_s": 0.0, "end_s": 0.1},
                                             {"phoneme": "AY1", "start_s": 0.3, "end_s": 0.2}]),
                         frontend)
    with pytest.raises(TextError):
        resolve_timeline(Utterance(visemes=[{"viseme": "ZZ", "start_s": 0, "end_s": 1}]),
                         frontend)


def test_duration_limit(frontend) -> None:
    from avatar_runtime.errors import AvatarError

    with pytest.raises(AvatarError, match="limit"):
        resolve_timeline(Utterance(text="word " * 200), frontend, max_duration_s=5.0)
