"""Speech in: audio (with or without its transcript) -> timed phonemes -> visemes, no torch.

``decode`` reads any common audio container by content (PyAV); ``features`` holds the MFCC and
DTW kernels; ``recognizer`` wraps PocketSphinx (word and phone recognition, forced alignment);
``aligner`` chooses and runs a method. ``docs/speech.md`` has the methods and their accuracy.
"""

from __future__ import annotations

import threading

from avatar_runtime.speech.aligner import Aligner, Alignment
from avatar_runtime.speech.decode import Audio, check_speech, decode_audio, resample

_LOCK = threading.Lock()
_DEFAULT: Aligner | None = None


def default_aligner() -> Aligner:
    """The process-wide aligner (its espeak engine and decoders are loaded once)."""
    global _DEFAULT
    with _LOCK:
        if _DEFAULT is None:
            _DEFAULT = Aligner()
        return _DEFAULT


__all__ = ["Aligner", "Alignment", "Audio", "check_speech", "decode_audio", "default_aligner",
           "resample"]
