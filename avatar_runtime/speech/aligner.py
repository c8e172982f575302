"""``Aligner``: speech audio (with or without its transcript) -> timed phonemes -> visemes.

Methods, named in ``Alignment.method``:

* ``"warp"`` (a transcript, any voice): synthesis and warp, as aeneas does. espeak-ng speaks
  the transcript, and its phoneme events give exact boundaries in *that* audio; the MFCCs of
  both signals are matched by dynamic time warping (``features.dtw``), and each boundary is
  carried through the warp onto the user's audio. espeak speaks at the user's tempo first (a
  second synthesis when the speech spans differ by more than 15 %), so the warp stays near the
  diagonal, and only the speech spans (leading and trailing silence cut) are warped.
* ``"sphinx"`` (a transcript): PocketSphinx's own forced alignment (``recognizer``). It needs a
  voice like the human speech it was trained on, and reports no path on espeak's.
* ``"auto"`` (a transcript, the default): PocketSphinx first recognises the words; where it
  hears at least half of the transcript (``AUTO_MATCH``: a voice like the human speech it was
  trained on) its alignment is used, else (or where it finds no path) the warp. The
  alignment's ``method`` says which ran.
* ``"words"`` (no transcript, the default): PocketSphinx recognises the words, which are then
  aligned as a transcript would be (``words+sphinx`` or ``words+warp``).
* ``"phones"`` (no transcript): PocketSphinx's phone recognition with its phone LM.

``docs/speech.md`` has what each scores on two engines' voices and which is the default.
Everything here is synchronous and runs in the caller's thread; espeak and each decoder hold
their own locks.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import numpy as np

from avatar_runtime.audio.tts import EspeakTTS, TTSEngine
from avatar_runtime.errors import AudioError, ParameterError
from avatar_runtime.speech.decode import Audio, check_speech, frame_levels, resample
from avatar_runtime.speech.features import ANALYSIS_HZ, HOP_S, cost_matrix, dtw, mfcc, warp_times
from avatar_runtime.speech.recognizer import Recognizer, transcript_words
from avatar_runtime.text.frames import FPS, sample_frames
from avatar_runtime.text.timings import TimedPhoneme, phonemes_to_visemes

WITH_TRANSCRIPT = ("auto", "sphinx", "warp")
WITHOUT_TRANSCRIPT = ("words", "phones")
SPAN_DB = 35.0
"""Frames within this many dB of the loudest belong to the speech span."""
AUTO_MATCH = 0.5
"""``auto`` trusts PocketSphinx's alignment when it recognises at least this share of the
transcript's words in the audio (a voice like those it was trained on), else it warps."""
TEMPO_TOLERANCE = 1.15
"""Spans differing by more than this factor get a second synthesis at the user's tempo."""


@dataclass(frozen=True)
class Alignment:
    """Timed phonemes of one audio signal."""

    phonemes: list[TimedPhoneme]
    """Back to back from 0 s to ``duration_s``; IPA (from espeak) or ARPAbet (from
    PocketSphinx), ``"sil"`` for silence."""
    duration_s: float
    transcript: str
    """The transcript given, or the words recognised."""
    method: str

    def visemes(self, fps: int = FPS) -> np.ndarray:
        """(frame_count(duration_s),) viseme IDs at ``fps`` (frame-centre rule)."""
        items = phonemes_to_visemes(self.phonemes, max_duration_s=self.duration_s + 1.0)
        return sample_frames(items, fps=fps, duration_s=self.duration_s,
                             max_duration_s=self.duration_s + 1.0)


def word_match(said: list[str], heard: list[str]) -> float:
    """Share of the words ``said`` that the recognizer ``heard``, in order (difflib)."""
    if not said:
        return 0.0
    blocks = difflib.SequenceMatcher(a=said, b=heard, autojunk=False).get_matching_blocks()
    return sum(b.size for b in blocks) / len(said)


def speech_span(levels: np.ndarray, margin: int = 3) -> tuple[int, int]:
    """[a, b) of the 10 ms frames from the first to the last one within ``SPAN_DB`` of the
    loudest, widened by ``margin`` frames each side."""
    loud = np.flatnonzero(levels > levels.max() - SPAN_DB)
    return max(0, int(loud[0]) - margin), min(len(levels), int(loud[-1]) + 1 + margin)


def _back_to_back(points: list[tuple[str, float]], end_s: float) -> list[TimedPhoneme]:
    """Phonemes from (symbol, start) points; silences merge, empty intervals drop."""
    out: list[TimedPhoneme] = []
    starts = np.maximum.accumulate(np.clip([p[1] for p in points], 0.0, end_s))
    for k, (sym, _) in enumerate(points):
        a = float(starts[k])
        b = float(starts[k + 1]) if k + 1 < len(points) else end_s
        if b - a <= 1e-4:
            continue
        if sym == "sil" and out and out[-1].phoneme == "sil":
            out[-1] = TimedPhoneme("sil", out[-1].start_s, b)
        else:
            out.append(TimedPhoneme(sym, a, b))
    if out and out[0].start_s > 0 and out[0].phoneme == "sil":
        out[0] = TimedPhoneme("sil", 0.0, out[0].end_s)
    elif not out or out[0].start_s > 0:
        out.insert(0, TimedPhoneme("sil", 0.0, out[0].start_s if out else end_s))
    return out


class Aligner:
    """Audio -> ``Alignment`` (module docstring).

    Args:
        tts: the espeak-ng engine the warp speaks the transcript with (default: made here).
        recognizer: PocketSphinx (default: made here, loaded on first use).
        with_transcript: ``"auto"`` (module docstring), ``"sphinx"`` or ``"warp"``; also how
            recognised words are aligned (``auto``: sphinx, warp where it finds no path).
        without_transcript: ``"words"`` or ``"phones"``.
        voice: the espeak voice of the warp's synthesis.
    """

    def __init__(self, tts: TTSEngine | None = None, recognizer: Recognizer | None = None, *,
                 with_transcript: str = "auto", without_transcript: str = "words",
                 voice: str = "en-us") -> None:
        if with_transcript not in WITH_TRANSCRIPT or without_transcript not in WITHOUT_TRANSCRIPT:
            raise ParameterError(f"methods: with a transcript one of {WITH_TRANSCRIPT}, without "
                                 f"one of {WITHOUT_TRANSCRIPT}")
        self.tts = tts if tts is not None else EspeakTTS()
        self.recognizer = recognizer if recognizer is not None else Recognizer()
        self.with_transcript, self.without_transcript = with_transcript, without_transcript
        self.voice = voice

    def align(self, audio: Audio, transcript: str | None = None, *,
              method: str | None = None) -> Alignment:
        """Timed phonemes of ``audio``; ``transcript``: what it says, if known.

        Raises:
            AudioError: no speech in the audio (``decode.check_speech``), none recognised, or
                (method ``"sphinx"`` alone) no alignment found.
            ParameterError: an unknown ``method``, or one that needs a transcript without one.
            TextInputError: an empty or unspeakable transcript.
            RecognizerUnavailableError: PocketSphinx is needed and not installed.
        """
        if method is not None and method not in WITH_TRANSCRIPT + WITHOUT_TRANSCRIPT:
            raise ParameterError(f"method is one of {WITH_TRANSCRIPT + WITHOUT_TRANSCRIPT}, not "
                                 f"{method!r}")
        check_speech(audio)
        if transcript is not None and not transcript.strip() or method in WITHOUT_TRANSCRIPT:
            transcript = None  # (a method without a transcript ignores one)
        method = method or (self.with_transcript if transcript is not None
                            else self.without_transcript)
        if transcript is None and method in WITH_TRANSCRIPT:
            raise ParameterError(f"method {method!r} needs a transcript")
        pcm = resample(audio.pcm, audio.sample_rate_hz, ANALYSIS_HZ)
        duration = audio.duration_s
        if method == "phones":
            phones = self.recognizer.phones(pcm)
            return Alignment(_back_to_back([(p.phoneme, p.start_s) for p in phones], duration),
                             duration, "", method)
        inner = method
        if transcript is None:  # "words": recognise them, then align them as a transcript
            words = self.recognizer.words(pcm)
            if not words:
                raise AudioError("no speech was recognised in the audio; send its transcript")
            transcript = " ".join(w for w, _, _ in words)
            inner = self.with_transcript
        if inner == "auto" and method != "words":
            heard = [w for w, _, _ in self.recognizer.words(pcm)]
            inner = "sphinx" if word_match(transcript_words(transcript), heard) >= AUTO_MATCH \
                else "warp"
        if inner in ("auto", "sphinx"):
            phones = self.recognizer.align(pcm, transcript)
            if phones is not None:
                used = "sphinx" if method != "words" else "words+sphinx"
                return Alignment(_back_to_back([(p.phoneme, p.start_s) for p in phones],
                                               duration), duration, transcript, used)
            if inner == "sphinx" and method == "sphinx":
                raise AudioError("PocketSphinx found no alignment of the transcript with this "
                                 "audio (a voice unlike human speech?); use the warp method")
        used = "warp" if method != "words" else "words+warp"
        return Alignment(self._warp(pcm, transcript, duration), duration, transcript, used)

    def _warp(self, pcm: np.ndarray, transcript: str, duration_s: float) -> list[TimedPhoneme]:
        """Synthesis and warp: espeak's boundaries carried onto ``pcm`` (16 kHz)."""
        hop = round(ANALYSIS_HZ * HOP_S)
        ua, ub = speech_span(frame_levels(pcm, ANALYSIS_HZ))
        rate = 1.0
        for _ in range(2):
            speech = self.tts.synthesize(transcript, voice=self.voice, rate=rate)
            synth = resample(speech.pcm, speech.sample_rate_hz, ANALYSIS_HZ)
            sa, sb = speech_span(frame_levels(synth, ANALYSIS_HZ))
            ratio = (sb - sa) / max(ub - ua, 1)
            if rate != 1.0 or 1 / TEMPO_TOLERANCE <= ratio <= TEMPO_TOLERANCE:
                break
            rate = float(np.clip(ratio, 0.5, 2.5))
        fs, fu = mfcc(synth[sa * hop: sb * hop]), mfcc(pcm[ua * hop: ub * hop])
        path = dtw(cost_matrix(fs, fu), band=max(100, int(0.3 * max(len(fs), len(fu)))))
        starts = np.array([p.start_s for p in speech.phonemes]) - sa * HOP_S
        inside = (starts >= 0) & (starts <= (sb - sa) * HOP_S)
        mapped = warp_times(path, np.clip(starts, 0.0, (sb - sa) * HOP_S)) + ua * HOP_S
        # boundaries in espeak's leading or trailing silence stay at the span's edges
        mapped = np.where(inside, mapped, np.where(starts < 0, ua * HOP_S, ub * HOP_S))
        points = [(p.phoneme, float(t)) for p, t in zip(speech.phonemes, mapped, strict=True)]
        return _back_to_back(points, duration_s)
