"""Fixtures for the speech tests: espeak-ng speech and the same audio in every container."""

from __future__ import annotations

import io

import av
import numpy as np
import pytest

from avatar_runtime.audio.tts import EspeakTTS, Speech

SENTENCE = "Please bring the blue map to the meeting tomorrow."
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


@pytest.fixture(scope="session")
def tts() -> EspeakTTS:
    return EspeakTTS()


@pytest.fixture(scope="session")
def speech(tts) -> Speech:
    """A sentence in espeak-ng's en-us+f3 variant (not the aligner's own voice)."""
    return tts.synthesize(SENTENCE, voice="en-us+f3", rate=0.9, pitch=65)
