"""Speech recognition and phone alignment with CMU PocketSphinx (the ``pocketsphinx`` wheel).

The wheel ships its US English acoustic model, the CMU dictionary, a word trigram LM and a
phone LM, so nothing downloads. Three uses, each on 16 kHz mono int16:

* ``words``: word recognition (the transcript of audio that came without one);
* ``phones``: phone recognition with the phone LM (``allphone``), no words involved;
* ``align``: forced alignment of a known transcript at the phone level. Words outside the CMU
  dictionary are added with our own G2P (``text.g2p``), so a name or a made-up word aligns.

It was trained on human speech; on espeak-ng's formant voice it recognises little and its
alignment finds no path, which ``align`` reports as None (``docs/speech.md`` has the figures).
Decoders are not thread-safe: one lock serialises each mode. The beam settings (``SPEED``)
halve the decoding time against the defaults on the same sentences.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from avatar_runtime.errors import RecognizerUnavailableError
from avatar_runtime.text.g2p import default_g2p
from avatar_runtime.text.normalize import Word, normalize_text, tokenize
from avatar_runtime.text.timings import TimedPhoneme

RATE_HZ = 16000
FRAME_S = 0.01
OFFSET_S = 0.0078
"""Where a boundary between frames ``s - 1`` and ``s`` lies: midway between the centres of
their 25.6 ms analysis windows, ``s * FRAME_S + OFFSET_S``. Measured on the evaluation's dev
sentences, PocketSphinx's boundaries were 7 ms early without it (docs/speech.md)."""
SPEED = {"maxhmmpf": 3000, "topn": 2}
"""Decoder settings: at most 3000 active HMMs per frame and 2 Gaussians; on the flite voices
the words are the same as with the defaults in 0.6x the time."""
POOL = 4
"""Live-stream phone decoders kept for reuse."""
INSTALL_HINT = "pip install 'pocketsphinx>=5,<6' (it ships its English models)"
_FILLERS = {"<s>", "</s>", "<sil>", "[NOISE]", "SIL", "+NSN+", "+SPN+", "NSN", "SPN"}


def _module() -> Any:
    try:
        import pocketsphinx
    except ImportError as err:  # the extra is part of the default install; say what to do
        raise RecognizerUnavailableError(
            f"audio without a transcript needs the speech recognizer ({err}): {INSTALL_HINT}"
        ) from err
    return pocketsphinx


def start(decoder: Any) -> None:
    """Start an utterance with the feature state reset (``reinit_feat``, 0.5 ms): live CMN
    would otherwise carry over from the audio decoded before, and the same audio would not
    decode the same (setting the mean back with ``set_cmn`` is not enough)."""
    decoder.reinit_feat()
    decoder.start_utt()


def _decode(decoder: Any, pcm: np.ndarray) -> None:
    start(decoder)
    decoder.process_raw(np.ascontiguousarray(pcm, "<i2").tobytes(), full_utt=True)
    decoder.end_utt()


def _phone(name: str, start: int, end: int) -> TimedPhoneme:
    sym = "sil" if name in _FILLERS else name
    return TimedPhoneme(sym, frame_time(start), frame_time(end))


def frame_time(frame: int) -> float:
    """Seconds of the boundary before decoder frame ``frame`` (0 stays 0)."""
    return frame * FRAME_S + OFFSET_S if frame > 0 else 0.0


def transcript_words(transcript: str) -> list[str]:
    """The transcript's words as the recognizer spells them (normalized text, lower case)."""
    return [t.text.lower() for t in tokenize(normalize_text(transcript)) if isinstance(t, Word)]


class Recognizer:
    """PocketSphinx's decoders, made on first use (module docstring).

    Raises:
        RecognizerUnavailableError: on first use, when pocketsphinx is not installed.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._words: Any = None
        self._phones: Any = None
        self._align: Any = None
        self._pool: list[Any] = []

    def _word_decoder(self) -> Any:
        if self._words is None:
            self._words = _module().Decoder(loglevel="FATAL", **SPEED)
        return self._words

    def words(self, pcm: np.ndarray) -> list[tuple[str, float, float]]:
        """(word, start_s, end_s) of each recognised word, fillers and silences left out."""
        with self._lock:
            d = self._word_decoder()
            _decode(d, pcm)
            segs = list(d.seg())
        out = []
        for s in segs:
            word = s.word.split("(")[0]  # "hello(2)": the second pronunciation
            if word not in _FILLERS and not word.startswith("["):
                out.append((word, frame_time(s.start_frame), frame_time(s.end_frame + 1)))
        return out

    @staticmethod
    def _phone_decoder() -> Any:
        ps = _module()
        return ps.Decoder(allphone=ps.get_model_path("en-us/en-us-phone.lm.bin"),
                          loglevel="FATAL", lw=2.0, beam=1e-20, pbeam=1e-20)

    def live_decoder(self) -> Any:
        """A phone decoder for one live stream alone (from the pool, else new: ~0.1 s)."""
        with self._lock:
            if self._pool:
                return self._pool.pop()
        return self._phone_decoder()

    def return_decoder(self, decoder: Any) -> None:
        """Give a live stream's decoder back (``POOL`` are kept)."""
        with self._lock:
            if len(self._pool) < POOL:
                self._pool.append(decoder)

    def phones(self, pcm: np.ndarray) -> list[TimedPhoneme]:
        """Phone recognition with the shipped phone LM: ARPAbet phones and ``sil``."""
        with self._lock:
            if self._phones is None:
                self._phones = self._phone_decoder()
            _decode(self._phones, pcm)
            segs = [(s.word, s.start_frame, s.end_frame + 1) for s in self._phones.seg()]
        return [_phone(w, a, b) for w, a, b in segs if b > a]

    def align(self, pcm: np.ndarray, transcript: str) -> list[TimedPhoneme] | None:
        """Forced alignment of ``transcript``: ARPAbet phones and ``sil`` with their times, or
        None when the decoder finds no path through the text (as on espeak-ng's voice)."""
        words = transcript_words(transcript)
        if not words:
            return None
        with self._lock:
            if self._align is None:  # its own decoder: alignment replaces the search
                self._align = _module().Decoder(loglevel="FATAL", **SPEED)
            d = self._align
            for w in set(words):
                if d.lookup_word(w) is None:
                    phones = [p.rstrip("012") for p in
                              default_g2p().phonemize([Word(w)])[0].arpabet]
                    d.add_word(w, " ".join(phones), update=True)
            try:
                d.set_align_text(" ".join(words))
                _decode(d, pcm)
                if d.hyp() is None:
                    return None
                d.set_alignment()
                _decode(d, pcm)
                result = d.get_alignment()
            except RuntimeError:  # "Failed to set up sub-word alignment": no path
                return None
            if result is None:
                return None
            phones = [(p.name, p.start, p.start + p.duration) for w in result for p in w]
        return [_phone(n, a, b) for n, a, b in phones if b > a]
