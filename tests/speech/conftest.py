"""Helpers for the speech tests: the same audio in every container (the ``tts`` and ``speech``
fixtures are in ``tests/conftest.py``, shared with the server tests)."""

from __future__ import annotations

import io

import av
import numpy as np

from tests.conftest import SPEECH_SENTENCE as SENTENCE

__all__ = ["CONTAINERS", "SENTENCE", "encode"]
CONTAINERS = {  # name -> (container format, codec, sample rate)
    "wav": ("wav", "pcm_s16le", 22050),
    "flac": ("flac", "flac", 22050),
    "mp3": ("mp3", "libmp3lame", 22050),
    "ogg-opus": ("ogg", "libopus", 48000),
    "webm-opus": ("webm", "libopus", 48000),
    "m4a-aac": ("ipod", "aac", 44100),
}


def encode(pcm: np.ndarray, rate: int, name: str) -> bytes:
    """``pcm`` (int16 mono at ``rate``) in container ``name`` of ``CONTAINERS``."""
    fmt, codec, out_rate = CONTAINERS[name]
    buf = io.BytesIO()
    with av.open(buf, "w", format=fmt) as c:
        stream = c.add_stream(codec, rate=out_rate, layout="mono")
        resampler = av.AudioResampler(format=stream.codec_context.codec.audio_formats[0].name,
                                      layout="mono", rate=out_rate)
        frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(pcm, np.int16)[None],
                                           format="s16", layout="mono")
        frame.sample_rate = rate
        for f in [*resampler.resample(frame), *resampler.resample(None)]:
            c.mux(stream.encode(f))
        c.mux(stream.encode(None))
    return buf.getvalue()
