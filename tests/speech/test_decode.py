"""Audio decoding by content (every container), resampling, and refusal of unusable audio."""

from __future__ import annotations

import io

import numpy as np
import pytest

from avatar_runtime.errors import AudioError
from avatar_runtime.speech.decode import MAX_AUDIO_BYTES, check_speech, decode_audio, resample
from tests.speech.conftest import CONTAINERS, encode


@pytest.mark.parametrize("name", sorted(CONTAINERS))
def test_every_container_decodes_by_content(speech, name):
    data = encode(speech.pcm, speech.sample_rate_hz, name)
    audio = decode_audio(data, 16000)  # bytes only: no file name, no extension
    assert audio.sample_rate_hz == 16000 and audio.pcm.dtype == np.int16
    # lossy codecs add priming and padding; the length stays within 60 ms of the original
    assert abs(audio.duration_s - speech.duration_s) < 0.06, (name, audio.duration_s)
    # the loud part is where the speech is: the 10 ms envelopes correlate with the original's,
    # allowing for a codec's priming delay (AAC: 1024 samples) of up to 50 ms
    ref = resample(speech.pcm, speech.sample_rate_hz, 16000).astype(np.float32)
    n = min(len(ref), len(audio.pcm)) // 160 * 160
    env = lambda x: np.abs(x[:n].astype(np.float32)).reshape(-1, 160).mean(1)  # noqa: E731
    a, b = env(ref), env(audio.pcm)
    best = max(np.corrcoef(a[: len(a) - k], b[k:])[0, 1] for k in range(6))
    assert best > 0.8, name
    check_speech(audio)


def test_resample_keeps_duration():
    pcm = (np.sin(np.arange(22050) * 0.05) * 8000).astype(np.int16)
    out = resample(pcm, 22050, 48000)
    assert abs(len(out) - 48000) <= 64 and out.dtype == np.int16


@pytest.mark.parametrize("data, message", [
    (b"", "empty"),
    (b"RIFF\x24\x00\x00\x00WAVEfmt ", "cannot be decoded"),
    (b"\x00" * 4000, "cannot be decoded"),
    (b"hello, this is text and not audio at all" * 20, "cannot be decoded"),
])
def test_undecodable_audio_is_refused(data, message):
    with pytest.raises(AudioError, match=message):
        decode_audio(data, 16000)


def test_truncated_file_is_refused_or_decodes_what_is_there(speech):
    data = encode(speech.pcm, speech.sample_rate_hz, "mp3")
    with pytest.raises(AudioError):
        decode_audio(data[:64], 16000)
    half = decode_audio(data[: len(data) // 2], 16000)  # a player plays the first half too
    assert 0.3 * speech.duration_s < half.duration_s < 0.7 * speech.duration_s


def test_too_long_is_refused_while_decoding():
    pcm = np.zeros(22050 * 5, np.int16)
    with pytest.raises(AudioError, match="more than the limit of 2 s"):
        decode_audio(encode(pcm, 22050, "flac"), 16000, max_s=2.0)
    with pytest.raises(AudioError, match="more than the limit"):
        decode_audio(b"\x00" * 100, 16000, max_bytes=50)


@pytest.mark.parametrize("rate", [0, 7999, 96001, 22050.0, True, "16000"])
def test_bad_rates_are_refused(rate):
    with pytest.raises(AudioError, match="sample rate"):
        decode_audio(b"x", rate)


def test_silence_and_noise_are_not_speech(speech):
    rate = 16000
    with pytest.raises(AudioError, match="silent"):
        check_speech(decode_audio(encode(np.zeros(rate, np.int16), rate, "wav"), rate))
    noise = np.random.default_rng(0).normal(0, 6000, rate).astype(np.int16)
    with pytest.raises(AudioError, match="noise"):
        check_speech(decode_audio(encode(noise, rate, "wav"), rate))
    with pytest.raises(AudioError, match="at least 100 ms"):
        check_speech(decode_audio(encode(speech.pcm[:500], speech.sample_rate_hz, "wav"), rate))


def test_an_hour_of_audio_is_refused_after_the_limit():
    """An hour of MP3 (one silent frame repeated: 2 MB) stops decoding at the limit."""
    import av

    frames = []
    buf = io.BytesIO()
    with av.open(buf, "w", format="mp3") as c:
        s = c.add_stream("libmp3lame", rate=8000, layout="mono")
        s.bit_rate = 8000
        pcm = av.AudioFrame.from_ndarray(np.zeros((1, 8000), np.int16), format="s16",
                                         layout="mono")
        pcm.sample_rate = 8000
        r = av.AudioResampler(format=s.codec_context.codec.audio_formats[0].name,
                              layout="mono", rate=8000)
        for f in r.resample(pcm):
            frames += [bytes(p) for p in s.encode(f)]
    one = frames[len(frames) // 2]
    hour = one * (3600 * 8000 // 576 + 1)  # 576 samples per MPEG-2.5 layer III frame
    assert len(hour) < MAX_AUDIO_BYTES
    with pytest.raises(AudioError, match="more than the limit of 120 s"):
        decode_audio(hour, 16000)


def test_live_opus_packets_decode_like_the_pcm(speech):
    """Live audio as Opus packets (what a browser's MediaRecorder or WebRTC makes)."""
    import av

    from avatar_runtime.speech.live import LiveAudio

    pcm48 = resample(speech.pcm, speech.sample_rate_hz, 48000)
    enc = av.CodecContext.create("libopus", "w")
    enc.sample_rate, enc.layout, enc.format = 48000, "mono", "s16"
    packets = []
    for i in range(0, len(pcm48) - 960, 960):
        f = av.AudioFrame.from_ndarray(pcm48[None, i:i + 960], format="s16", layout="mono")
        f.sample_rate = 48000
        packets += [bytes(p) for p in enc.encode(f)]
    live = LiveAudio("opus", 0, 22050)
    asr, out = zip(*(live.push(p) for p in packets), strict=True)
    got = np.concatenate(out)
    assert abs(len(got) / 22050 - len(pcm48) / 48000) < 0.1
    ref = resample(speech.pcm, speech.sample_rate_hz, 22050).astype(np.float32)
    env = lambda x: np.abs(x[: len(x) // 441 * 441]).reshape(-1, 441).mean(1)  # noqa: E731
    a, b = env(ref), env(got.astype(np.float32))
    n = min(len(a), len(b))
    assert max(np.corrcoef(a[:n - k], b[k:n])[0, 1] for k in range(4)) > 0.8
    with pytest.raises(AudioError, match="Opus packet"):
        live.push(b"\xff" * 3)
    with pytest.raises(AudioError, match="whole 2-byte"):
        LiveAudio("pcm_s16le", 16000, 22050).push(b"\x01")
    with pytest.raises(AudioError, match="one of"):
        LiveAudio("mp3", 16000, 22050)


@pytest.mark.parametrize("rate", [268_451_456, 1_073_757_824, 1, 3999])
def test_a_file_rate_outside_the_range_is_refused_before_resampling(rate):
    """The fuzz finding of 2026-12-18: a WAV whose rate field had one bit flipped (268 MHz) took
    FFmpeg's resampler 3-15 s to set up; now it is refused at its first frame, at once."""
    import struct

    data = bytes(2 * 4000)
    wav = (b"RIFF" + struct.pack("<I", 36 + len(data)) + b"WAVEfmt "
           + struct.pack("<IHHIIHH", 16, 1, 1, rate, 2 * rate % 2**32, 2, 16)
           + b"data" + struct.pack("<I", len(data)) + data)
    with pytest.raises(AudioError, match="sample rate of"):  # before: "no samples", seconds on
        decode_audio(wav, 16000)
