"""The actor's script: the word list, random sentences, and the take's phoneme timeline."""

from __future__ import annotations

import numpy as np
import pytest

from avatar_runtime.text.durations import speech_rate
from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.g2p import default_g2p
from avatar_runtime.text.timings import validate_intervals
from training.data.script import make_sentence, word_list, write_script

FPS = 25


@pytest.fixture(scope="module")
def frontend() -> TextFrontend:
    return TextFrontend()


@pytest.fixture(scope="module")
def words() -> list[str]:
    return word_list()


def test_word_list_is_sorted_common_lowercase_words(words: list[str]) -> None:
    assert len(words) > 3000
    assert words == sorted(words) and len(set(words)) == len(words)
    assert all(w.isascii() and w.isalpha() and w.islower() and 2 <= len(w) <= 10 for w in words)
    for common in ("about", "house", "water", "friend", "good"):
        assert common in words
    assert word_list() == words  # deterministic


def test_word_list_limits_and_lengths() -> None:
    short = word_list(min_len=3, max_len=5, limit=500)
    assert len(short) == 500 and all(3 <= len(w) <= 5 for w in short)
    assert set(word_list(limit=100)) <= set(word_list(limit=1000))  # the most common first


def test_every_word_has_a_lexicon_pronunciation(words: list[str]) -> None:
    g2p = default_g2p()
    assert all(g2p.word(w).source == "lexicon" for w in words[::25])


def test_sentences_are_well_formed_and_deterministic(
    words: list[str], frontend: TextFrontend
) -> None:
    rng = np.random.default_rng(0)
    sentences = [make_sentence(words, rng) for _ in range(60)]
    again = np.random.default_rng(0)
    assert sentences == [make_sentence(words, again) for _ in range(60)]
    assert any("," in s for s in sentences)
    assert {s[-1] for s in sentences} == {".", "?", "!"}
    for s in sentences:
        assert s[0].isupper()
        assert 4 <= len(s.split()) <= 12
        assert frontend.run(s).phonemes  # the frontend speaks it


def test_script_covers_the_take_exactly(frontend: TextFrontend) -> None:
    n = 500
    script = write_script(n, np.random.default_rng(4), frontend, lambda t: 1.0, fps=FPS)
    assert script.duration_s == n / FPS
    ph = script.phonemes
    validate_intervals(ph, max_duration_s=script.duration_s)
    assert ph[0].start_s == 0.0 and ph[-1].end_s == script.duration_s
    assert ph[0].phoneme == "sil"  # the take opens with a pause
    for a, b in zip(ph[:-1], ph[1:], strict=True):
        assert b.start_s == a.end_s  # back to back
        assert not (a.phoneme == b.phoneme == "sil")  # silences merged
    assert len(script.sentences) >= 2
    silence = sum(p.end_s - p.start_s for p in ph if p.phoneme == "sil")
    assert 0.1 < silence / script.duration_s < 0.5  # pauses between phrases, mostly speech


def test_script_is_deterministic(frontend: TextFrontend) -> None:
    a = write_script(300, np.random.default_rng(9), frontend, lambda t: 1.0)
    b = write_script(300, np.random.default_rng(9), frontend, lambda t: 1.0)
    c = write_script(300, np.random.default_rng(10), frontend, lambda t: 1.0)
    assert a == b
    assert a.sentences != c.sentences


def test_rate_follows_rate_at_per_sentence(frontend: TextFrontend) -> None:
    calls: list[float] = []

    def rate_at(t: float) -> float:
        calls.append(t)
        return 0.8 if t < 10.0 else 1.2

    script = write_script(500, np.random.default_rng(1), frontend, rate_at)
    assert len(calls) == len(script.sentences)
    assert calls == sorted(calls) and all(0 <= t < 20.0 for t in calls)
    slow = [p for p in script.phonemes if p.end_s < 9.0]
    fast = [p for p in script.phonemes if p.start_s > 12.0]
    assert speech_rate(slow) < speech_rate(fast)


def test_tiny_take_is_silence_or_a_cut_sentence(frontend: TextFrontend) -> None:
    for n in (1, 5, 30):
        script = write_script(n, np.random.default_rng(n), frontend, lambda t: 1.0)
        assert script.phonemes[-1].end_s == n / FPS
        validate_intervals(script.phonemes, max_duration_s=n / FPS)


def test_whole_sentences_are_never_cut_and_their_starts_are_on_the_timeline(frontend) -> None:
    """A capture take's transcript must be what its audio says: with ``whole_sentences`` the
    take ends in silence, and each sentence's start is where its phonemes begin."""
    n = 125
    for seed in range(5):
        script = write_script(n, np.random.default_rng(seed), frontend, lambda t: 1.0, fps=FPS,
                              whole_sentences=True)  # fmt: skip
        assert script.phonemes[-1].phoneme == "sil"
        assert len(script.starts) == len(script.sentences) >= 1
        for text, start in zip(script.sentences, script.starts, strict=True):
            spoken = frontend.run(text)
            assert start + spoken.speech_s <= n / FPS + 1e-9  # it fits: nothing cut
            first = next(p for p in spoken.phonemes if p.phoneme != "sil")
            at = start + first.start_s
            assert any(abs(p.start_s - at) < 1e-6 and p.phoneme == first.phoneme
                       for p in script.phonemes)  # fmt: skip


def test_given_sentences_are_said_in_order_then_silence(frontend) -> None:
    said = ["I really did not expect to see you here today.", "Good morning."]
    script = write_script(250, np.random.default_rng(0), frontend, lambda t: 1.0, fps=FPS,
                          sentences=said)  # fmt: skip
    assert script.sentences == said and len(script.starts) == 2
    end = script.starts[-1] + frontend.run(said[-1]).speech_s
    assert all(p.phoneme == "sil" for p in script.phonemes if p.start_s >= end - 1e-9)
    validate_intervals(script.phonemes, max_duration_s=250 / FPS)
    short = write_script(20, np.random.default_rng(0), frontend, lambda t: 1.0, fps=FPS,
                         sentences=said)  # fmt: skip
    assert short.sentences == said[:1]  # a take too short for both cuts the first, as any take
