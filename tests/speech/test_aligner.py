"""The aligner on espeak-ng speech in a voice unlike its own: timings close to the truth."""

from __future__ import annotations

import numpy as np
import pytest

from avatar_runtime.errors import AudioError, RecognizerUnavailableError, TextInputError
from avatar_runtime.speech import Aligner, decode_audio
from avatar_runtime.speech.features import cost_matrix, dtw, mfcc, warp_times
from avatar_runtime.text.frames import sample_frames
from avatar_runtime.text.timings import phonemes_to_visemes
from tests.speech.conftest import SENTENCE, encode


@pytest.fixture(scope="module")
def aligner(tts) -> Aligner:
    return Aligner(tts)


def truth_frames(speech) -> np.ndarray:
    items = phonemes_to_visemes(speech.phonemes)
    return sample_frames(items, duration_s=speech.duration_s)


def agreement(a: np.ndarray, b: np.ndarray) -> float:
    n = min(len(a), len(b))
    assert abs(len(a) - len(b)) <= 1
    return float((a[:n] == b[:n]).mean())


def back_to_back(alignment) -> None:
    ph = alignment.phonemes
    assert ph[0].start_s == 0 and abs(ph[-1].end_s - alignment.duration_s) < 1e-6
    assert all(abs(p.end_s - q.start_s) < 1e-9 for p, q in zip(ph, ph[1:], strict=False))
    assert all(p.end_s > p.start_s for p in ph)
    assert all(not (p.phoneme == q.phoneme == "sil") for p, q in zip(ph, ph[1:], strict=False))


def test_dtw_finds_the_cheapest_path():
    rng = np.random.default_rng(1)
    for _ in range(10):
        n, m = rng.integers(2, 25, 2)
        c = rng.random((n, m)).astype(np.float32)
        d = np.full((n + 1, m + 1), np.inf)
        d[0, 0] = 0
        for i in range(1, n + 1):
            for j in range(1, m + 1):
                d[i, j] = c[i - 1, j - 1] + min(d[i - 1, j - 1], d[i - 1, j], d[i, j - 1])
        path = dtw(c)
        assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (n - 1, m - 1)
        assert np.all(np.diff(path, axis=0) >= 0)
        assert c[path[:, 0], path[:, 1]].sum() == pytest.approx(d[n, m], rel=1e-5)


def test_warp_recovers_a_known_stretch(speech):
    # the same features with every other frame doubled (1.5x slower): times scale by 1.5
    a = mfcc(speech.pcm, speech.sample_rate_hz)
    b = np.repeat(a, np.arange(len(a)) % 2 + 1, axis=0)
    path = dtw(cost_matrix(a, b), band=100)
    t = np.array([0.5, 1.0, 1.5])
    assert np.allclose(warp_times(path, t), 1.5 * t, atol=0.03)


@pytest.mark.parametrize("method", ["auto", "warp"])
def test_forced_alignment_matches_the_truth(aligner, speech, method):
    audio = decode_audio(encode(speech.pcm, speech.sample_rate_hz, "ogg-opus"), 22050)
    got = aligner.align(audio, SENTENCE, method=method)
    back_to_back(got)
    assert got.method in (("sphinx", "warp") if method == "auto" else ("warp",))
    assert got.transcript == SENTENCE
    # the held-out means are 89 % (warp) and 67 % (sphinx, on espeak's voice): docs/speech.md
    floor = 0.75 if got.method == "warp" else 0.6
    assert agreement(got.visemes(), truth_frames(speech)) >= floor


def test_warp_is_better_than_no_alignment(aligner, speech):
    """The warp must beat evenly spread phonemes (the same sequence, no acoustic evidence)."""
    from avatar_runtime.speech.aligner import Alignment
    from avatar_runtime.text.timings import TimedPhoneme

    audio = decode_audio(encode(speech.pcm, speech.sample_rate_hz, "wav"), 22050)
    got = aligner.align(audio, SENTENCE, method="warp")
    inner = [p for p in got.phonemes if p.phoneme != "sil"]
    a, b = got.phonemes[0].end_s, got.phonemes[-1].start_s
    step = (b - a) / len(inner)
    even = [TimedPhoneme("sil", 0.0, a)] + [
        TimedPhoneme(p.phoneme, a + k * step, a + (k + 1) * step) for k, p in enumerate(inner)
    ] + [TimedPhoneme("sil", b, got.duration_s)]
    spread = Alignment(even, got.duration_s, SENTENCE, "even")
    truth = truth_frames(speech)
    assert agreement(got.visemes(), truth) > agreement(spread.visemes(), truth) + 0.1


def test_without_transcript_every_method_gives_a_timeline(aligner, speech):
    audio = decode_audio(encode(speech.pcm, speech.sample_rate_hz, "flac"), 22050)
    for method in ("phones", "words"):
        try:
            got = aligner.align(audio, method=method)
        except AudioError as err:  # espeak's voice may be recognised as nothing at all
            assert "no speech was recognised" in str(err)
            continue
        back_to_back(got)
        assert got.method in ("phones", "words+sphinx", "words+warp")
        assert len(got.visemes()) == pytest.approx(audio.duration_s * 25, abs=1)


def test_unusable_audio_and_transcripts(aligner, speech):
    rate = 22050
    with pytest.raises(AudioError, match="silent"):
        aligner.align(decode_audio(encode(np.zeros(rate, np.int16), rate, "wav"), rate), "hi")
    audio = decode_audio(encode(speech.pcm, speech.sample_rate_hz, "wav"), rate)
    with pytest.raises(TextInputError):
        aligner.align(audio, "!!! ???", method="warp")


def test_missing_recognizer_says_what_to_install(monkeypatch, speech):
    import builtins

    real = builtins.__import__

    def no_sphinx(name, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        if name == "pocketsphinx":
            raise ImportError("No module named 'pocketsphinx'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_sphinx)
    from avatar_runtime.speech.recognizer import Recognizer

    audio = decode_audio(encode(speech.pcm, speech.sample_rate_hz, "wav"), 22050)
    with pytest.raises(RecognizerUnavailableError, match="pip install"):
        Aligner(recognizer=Recognizer()).align(audio)


def test_methods_are_checked_and_a_method_without_transcript_ignores_one(aligner, speech):
    from avatar_runtime.errors import ParameterError

    audio = decode_audio(encode(speech.pcm, speech.sample_rate_hz, "wav"), 22050)
    with pytest.raises(ParameterError, match="method is one of"):
        aligner.align(audio, SENTENCE, method="bogus")
    assert aligner.align(audio, SENTENCE, method="phones").transcript == ""
    with pytest.raises(ParameterError, match="needs a transcript"):
        aligner.align(audio, "  ", method="warp")
