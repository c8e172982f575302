"""The synthetic actor's voice: espeak-ng speaks each sentence, and the motion follows its timing.

A capture take has a sound track, and the face must move with it. ``SpokenFrontend`` stands in
for ``TextFrontend`` in ``write_script``: each ``run(text, rate)`` synthesizes the sentence with
espeak-ng (``avatar_runtime.audio.tts``) and returns espeak's own phoneme timings (whose sample
indices are the PCM's, so they are in sync by construction) as ARPAbet with stress, which the
motion model reads. It keeps every sentence's PCM; ``take_audio`` lays them on the take's
timeline at the starts the script chose, silence between them.

An IPA phone with no CMU equivalent (rare in en-us) takes the ARPAbet phoneme of its viseme, so
the mouth shape is the one the runtime would give that phone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avatar_runtime.audio.tts import EspeakTTS, Speech
from avatar_runtime.errors import TextError
from avatar_runtime.text.timings import TimedPhoneme
from avatar_runtime.text.visemes import (
    ARPABET_TO_IPA,
    ARPABET_VOWELS,
    VISEMES,
    ipa_to_arpabet,
    ipa_to_viseme,
    phoneme_to_viseme,
)

#: The voice of every synthetic actor's takes.
VOICE = "en-us"


def _viseme_arpabet() -> dict[int, str]:
    """Viseme ID -> the first ARPAbet phoneme (alphabetical) that has it, for fallbacks."""
    out: dict[int, str] = {}
    for arpa in sorted(ARPABET_TO_IPA):
        out.setdefault(phoneme_to_viseme(arpa + ("0" if arpa in ARPABET_VOWELS else "")), arpa)
    return out


_BY_VISEME = _viseme_arpabet()


def to_arpabet(symbol: str) -> str:
    """One espeak IPA phone as ARPAbet with stress (``"sil"`` for silence)."""
    try:
        return ipa_to_arpabet(symbol)
    except TextError:
        vis = ipa_to_viseme(symbol)  # raises for a phone the viseme table does not know
        arpa = _BY_VISEME.get(vis)
        if arpa is None:
            raise TextError(f"no ARPAbet phoneme has viseme {VISEMES[vis]} ({symbol!r})") from None
        if arpa in ARPABET_VOWELS:
            arpa += "1" if "ˈ" in symbol else "2" if "ˌ" in symbol else "0"
        return arpa


@dataclass(frozen=True)
class SpokenSentence:
    """What ``SpokenFrontend.run`` returns: the fields ``write_script`` reads, and the audio."""

    text: str
    phonemes: list[TimedPhoneme]
    speech_s: float
    speech: Speech


class SpokenFrontend:
    """``write_script``'s frontend, speaking through espeak-ng (module docstring).

    Args:
        tts: the engine (default: a new ``EspeakTTS``; raises ``TTSUnavailableError`` naming
            what to install when libespeak-ng is missing).
        voice: the espeak-ng voice.
        pitch: espeak's base pitch 0-100.
    """

    def __init__(self, tts: EspeakTTS | None = None, *, voice: str = VOICE,
                 pitch: int = 50) -> None:  # fmt: skip
        self.tts = tts or EspeakTTS()
        self.voice, self.pitch = voice, pitch
        self.spoken: list[SpokenSentence] = []

    @property
    def sample_rate_hz(self) -> int:
        return self.tts.sample_rate_hz

    def run(self, text: str, *, rate: float = 1.0) -> SpokenSentence:
        speech = self.tts.synthesize(text, voice=self.voice, rate=rate, pitch=self.pitch)
        phonemes = [TimedPhoneme(to_arpabet(p.phoneme), p.start_s, p.end_s)
                    for p in speech.phonemes]  # fmt: skip
        result = SpokenSentence(text, phonemes, speech.duration_s, speech)
        self.spoken.append(result)
        return result

    def reset(self) -> None:
        """Forget the sentences spoken so far (before the next take)."""
        self.spoken.clear()

    def kept(self, sentences: list[str]) -> list[SpokenSentence]:
        """The spoken sentences the script kept, in its order (it may have drawn others again
        and dropped them)."""
        out, k = [], 0
        for text in sentences:
            while k < len(self.spoken) and self.spoken[k].text != text:
                k += 1
            if k == len(self.spoken):
                raise ValueError(f"the script kept a sentence that was never spoken: {text!r}")
            out.append(self.spoken[k])
            k += 1
        return out


def take_audio(sentences: list[SpokenSentence], starts: list[float], duration_s: float,
               sample_rate_hz: int) -> np.ndarray:  # fmt: skip
    """The take's int16 mono track: each sentence's PCM from its start, silence elsewhere.

    ``sentences`` are the ones the script kept, in order (``starts`` has one per sentence);
    a sentence running past ``duration_s`` is cut there.
    """
    if len(sentences) != len(starts):
        raise ValueError(f"{len(sentences)} sentences but {len(starts)} starts")
    n = round(duration_s * sample_rate_hz)
    out = np.zeros(n, dtype=np.int16)
    for sentence, start in zip(sentences, starts, strict=True):
        if sentence.speech.sample_rate_hz != sample_rate_hz:
            raise ValueError(f"a sentence at {sentence.speech.sample_rate_hz} Hz in a "
                             f"{sample_rate_hz} Hz take")  # fmt: skip
        i = round(start * sample_rate_hz)
        pcm = sentence.speech.pcm[: max(0, n - i)]
        out[i : i + len(pcm)] = pcm
    return out
