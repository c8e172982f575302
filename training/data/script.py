"""What the synthetic actor says: English sentences from a word list, timed by the text frontend.

Words come from the gruut lexicon the G2P reads (``avatar_runtime.text.g2p``), so every word has a
dictionary pronunciation. The lexicon (CMUdict-like, 125k entries) has no word frequencies and is
mostly names, so "common" is taken from another file of the same package: the vocabulary of
gruut's English part-of-speech tagger (``pos/model.crf``, a CRF trained on tagged text). Its
``word:`` features name the words it saw often enough to keep a weight; a word is common if it
appears there in lower case (names appear capitalised) and is in the lexicon, about 7,000 words.
They are ranked by the summed absolute weight of their features (a proxy for how often the
tagger saw them) when ``limit`` cuts the list. Both files are opened read-only.

Sentences are random word sequences (no grammar: the actor reads word lists with sentence
prosody), 4-12 words, sometimes with commas. ``write_script`` runs each through
``TextFrontend.run`` and lays them end to end with pauses between them. The speaking rate
follows the style at sentence granularity: a sentence is spoken at the rate the style has when it
starts (the frontend takes one rate per call), and the pause after it is divided by that rate.
The take's end cuts the last sentence wherever it falls, as a recording that stops mid-sentence
would; ``Script.sentences`` holds every sentence begun.
"""

from __future__ import annotations

import base64
import binascii
import sqlite3
from collections.abc import Callable, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from avatar_runtime.text.durations import MAX_RATE, MIN_RATE, SILENCE
from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.g2p import default_lang_dir
from avatar_runtime.text.timings import TimedPhoneme, validate_intervals

#: Sentence lengths in words (inclusive).
SENTENCE_WORDS = (4, 12)
#: Chance of a comma after a word inside a sentence (never after the first or the last two).
COMMA_P = 0.08
#: Sentence ends and their probabilities.
ENDINGS = ((".", 0.6), ("?", 0.25), ("!", 0.15))
#: Left out of the vocabulary: profanity the tagger's web text holds (the scripts appear in docs).
EXCLUDED = frozenset(
    {"ass", "crap", "crappy", "damn", "damned", "fucking", "goddamn", "retarded", "shit"}
)
#: Sentences drawn again, at most, for one that ends inside the take (``whole_sentences``).
REDRAWS = 30
#: Shortest phoneme kept when the take's end cuts one (s); a shorter tail becomes silence.
MIN_CUT_S = 0.01


@lru_cache(maxsize=1)
def _ranked_words() -> tuple[tuple[str, float], ...]:
    """``(word, score)`` of the common lexicon words, best first (module docstring)."""
    import pycrfsuite  # gruut's dependency, as in g2p.py

    root = default_lang_dir()
    tagger = pycrfsuite.Tagger()
    tagger.open(str(root / "pos" / "model.crf"))
    score: dict[str, float] = {}
    for (attr, _label), weight in tagger.info().state_features.items():
        if not attr.startswith("word:"):
            continue
        try:
            word = base64.b64decode(attr[5:], validate=True).decode("utf-8")
        except (binascii.Error, UnicodeDecodeError):
            continue
        if word.isascii() and word.isalpha() and word.islower():
            score[word] = score.get(word, 0.0) + abs(weight)
    tagger.close()
    uri = f"{(root / 'lexicon.db').resolve().as_uri()}?mode=ro&immutable=1"
    with closing(sqlite3.connect(uri, uri=True)) as db:
        lexicon = {row[0] for row in db.execute("SELECT DISTINCT word FROM word_phonemes")}
    common = [(w, s) for w, s in score.items() if w in lexicon and w not in EXCLUDED]
    return tuple(sorted(common, key=lambda ws: (-ws[1], ws[0])))


def word_list(min_len: int = 2, max_len: int = 10, limit: int | None = 20000) -> list[str]:
    """Common lowercase alphabetic English words that the lexicon pronounces.

    Args:
        min_len: shortest word in letters.
        max_len: longest word in letters.
        limit: keep at most this many, the most common first (None: all, about 7,000).

    Returns:
        The words, sorted alphabetically (the same list on every call and machine).
    """
    words = [w for w, _ in _ranked_words() if min_len <= len(w) <= max_len]
    if limit is not None:
        words = words[:limit]
    return sorted(words)


def make_sentence(words: Sequence[str], rng: np.random.Generator) -> str:
    """A random sentence: 4-12 words of ``words``, capitalised, maybe commas, ending . ? or !.

    Args:
        words: the vocabulary (non-empty).
        rng: the only source of randomness.

    Returns:
        e.g. ``"Winter found, a river quite loud?"``.
    """
    if not words:
        raise ValueError("make_sentence needs at least one word")
    n = int(rng.integers(SENTENCE_WORDS[0], SENTENCE_WORDS[1] + 1))
    picked = [words[int(i)] for i in rng.integers(len(words), size=n)]
    commas = rng.random(n) < COMMA_P  # (n,)
    parts = [w + ("," if 0 < k < n - 2 and commas[k] else "") for k, w in enumerate(picked)]
    parts[0] = parts[0][:1].upper() + parts[0][1:]
    marks, probs = zip(*ENDINGS, strict=True)
    end = marks[int(rng.choice(len(marks), p=np.array(probs)))]
    return " ".join(parts) + end


@dataclass(frozen=True)
class Script:
    """What a take says, and when."""

    sentences: list[str]
    """The sentences in order (the last one may be cut by the take's end)."""
    phonemes: list[TimedPhoneme]
    """One timeline for the take: ARPAbet with stress and ``"sil"``, back to back from 0 s to
    ``duration_s`` exactly, neighbouring silences merged."""
    duration_s: float
    """Length of the take: ``n_frames / fps``."""
    starts: list[float] = field(default_factory=list)
    """Where each sentence begins (s), in the order of ``sentences``."""


def _append(out: list[TimedPhoneme], phoneme: str, start: float, end: float) -> None:
    """Append one phoneme, merging a silence into a silence before it."""
    if phoneme == SILENCE and out and out[-1].phoneme == SILENCE:
        out[-1] = TimedPhoneme(SILENCE, out[-1].start_s, end)
    else:
        out.append(TimedPhoneme(phoneme, start, end))


def write_script(
    n_frames: int,
    rng: np.random.Generator,
    frontend: TextFrontend,
    rate_at: Callable[[float], float],
    *,
    fps: int = 25,
    pause_s: tuple[float, float] = (0.25, 0.9),
    words: Sequence[str] | None = None,
    whole_sentences: bool = False,
    sentences: Sequence[str] | None = None,
) -> Script:
    """Sentences through the frontend, end to end with pauses, until the take is full.

    The take opens with a pause; then each sentence is spoken at ``rate_at(its start)`` and
    followed by a pause uniform in ``pause_s`` divided by that rate (added to the frontend's own
    sentence-final silence). The last sentence is cut at ``n_frames / fps``.

    Args:
        n_frames: frames in the take.
        rng: the only source of randomness.
        frontend: the text frontend (its G2P and duration model).
        rate_at: speaking-rate factor at a time in seconds (from the style); clipped to the
            frontend's accepted range.
        fps: frames per second.
        pause_s: (shortest, longest) pause between sentences at rate 1, in seconds.
        words: the vocabulary; default ``word_list()``.
        whole_sentences: never cut a sentence: one that would run past the end is drawn again
            (up to ``REDRAWS`` times), and the take ends in silence instead (a capture take,
            whose transcript must be what its audio says).
        sentences: say these, in order, instead of drawn ones; the take is silent after the
            last (figures that compare actors on the same words).

    Returns:
        The ``Script``.

    Raises:
        ValueError: bad sizes or pauses.
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
        raise ValueError(f"n_frames must be a positive int, not {n_frames!r}")
    if not 0 <= pause_s[0] <= pause_s[1]:
        raise ValueError(f"pause_s must be (shortest, longest) >= 0, not {pause_s}")
    vocabulary = word_list() if words is None else words
    total = n_frames / fps
    given = None if sentences is None else iter(sentences)
    said: list[str] = []
    starts: list[float] = []
    out: list[TimedPhoneme] = []
    t = float(rng.uniform(*pause_s))
    if t > 0:
        _append(out, SILENCE, 0.0, min(t, total))
    while t < total:
        text = make_sentence(vocabulary, rng) if given is None else next(given, None)
        if text is None:  # the given sentences are said
            _append(out, SILENCE, t, total)
            break
        rate = float(np.clip(rate_at(t), MIN_RATE, MAX_RATE))
        result = frontend.run(text, rate=rate)
        for _ in range(REDRAWS if whole_sentences and given is None else 0):
            if t + result.speech_s <= total:
                break
            text = make_sentence(vocabulary, rng)
            result = frontend.run(text, rate=rate)
        if whole_sentences and t + result.speech_s > total:
            _append(out, SILENCE, t, total)
            break
        said.append(text)
        starts.append(t)
        for p in result.phonemes:
            start, end = t + p.start_s, min(t + p.end_s, total)
            if start >= total:
                break
            if end - start < MIN_CUT_S:  # a sliver at the cut: silence instead
                _append(out, SILENCE, start, end)
            else:
                _append(out, p.phoneme, start, end)
        t += result.speech_s
        pause = float(rng.uniform(*pause_s)) / rate
        if t < total and pause > 0:
            _append(out, SILENCE, t, min(t + pause, total))
        t += pause
    if out[-1].end_s < total:  # only when pause_s is (0, 0) and the last sentence fit exactly
        _append(out, SILENCE, out[-1].end_s, total)
    out[-1] = TimedPhoneme(out[-1].phoneme, out[-1].start_s, total)
    validate_intervals(out, max_duration_s=total)
    return Script(sentences=said, phonemes=out, duration_s=total, starts=starts)
