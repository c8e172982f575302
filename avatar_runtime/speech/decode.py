"""Audio in: bytes of any common container -> mono int16 PCM at one rate, checked for speech.

``decode_audio`` reads the bytes through PyAV (FFmpeg) by their content, never by a file name:
WAV, FLAC, MP3, Ogg/Opus, WebM/Opus and AAC in MP4/M4A all open the same way, and the first
audio stream is resampled to mono s16 at the rate asked for. ``resample`` does the same for raw
PCM (the live input). ``check_speech`` refuses what no aligner can use, each with one sentence:
empty, silent, or noise (spectral flatness near that of white noise).
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import av
import numpy as np

from avatar_runtime.errors import AudioError

MAX_AUDIO_BYTES = 16 * 1024 * 1024
"""Largest encoded audio accepted (16 MiB: about 8 minutes of 16 kHz WAV, hours of Opus)."""
MAX_AUDIO_S = 120.0
"""Longest audio accepted by default, in seconds."""
MIN_RATE_HZ, MAX_RATE_HZ = 8000, 96000
"""Sample rates a caller may declare for raw PCM."""
SILENT_DBFS = -50.0
"""Audio whose loudest 10 ms stays below this level is silence."""
FLATNESS_HZ = 16000
NOISE_FLATNESS = 0.25
"""Median spectral flatness of the loud frames above which a signal is noise, not speech:
white noise scores 0.56-0.59 on this measure at any rate, a 4-tap low-passed noise 0.32, the
espeak-ng and flite voices 0.001-0.032."""


@dataclass(frozen=True, slots=True)
class Audio:
    """Decoded mono audio."""

    pcm: np.ndarray
    """``(n,)`` int16 samples (read-only)."""
    sample_rate_hz: int

    @property
    def duration_s(self) -> float:
        return len(self.pcm) / self.sample_rate_hz


FILE_RATES_HZ = (4000, 384_000)
"""Sample rates a file may have (telephony to hi-res). Outside them the file is refused before
resampling: a damaged header's rate of 268 MHz took FFmpeg's resampler 3-15 s to set up for a
300-byte upload (found by benchmarks/fuzz_long.py)."""


def check_rate(rate_hz: object) -> int:
    """A declared sample rate, as int; ``AudioError`` outside 8-96 kHz."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int) \
            or not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise AudioError(f"the sample rate must be an integer in {MIN_RATE_HZ}-{MAX_RATE_HZ} Hz, "
                         f"not {rate_hz!r}")
    return rate_hz


def _frozen(pcm: np.ndarray, rate: int) -> Audio:
    pcm = np.ascontiguousarray(pcm, np.int16)
    pcm.setflags(write=False)
    return Audio(pcm, rate)


def decode_audio(data: bytes, rate_hz: int, *, max_bytes: int = MAX_AUDIO_BYTES,
                 max_s: float = MAX_AUDIO_S) -> Audio:
    """Decode ``data`` (any container PyAV reads) to mono int16 at ``rate_hz``.

    Raises:
        AudioError: empty or over ``max_bytes``, not audio FFmpeg can read, no audio stream,
            a sample rate outside ``FILE_RATES_HZ``, nothing decodable, or longer than
            ``max_s`` (checked while decoding, so an hour of audio is refused after ``max_s``
            of it, not after all of it).
    """
    rate_hz = check_rate(rate_hz)
    if not data:
        raise AudioError("the audio is empty (0 bytes)")
    if len(data) > max_bytes:
        raise AudioError(f"the audio is {len(data)} bytes, more than the limit of {max_bytes}")
    limit = round(max_s * rate_hz)
    chunks: list[np.ndarray] = []
    n = 0
    try:
        with av.open(io.BytesIO(data), mode="r", metadata_errors="ignore") as container:
            if not container.streams.audio:
                raise AudioError("the file has no audio stream")
            stream = container.streams.audio[0]
            resampler = av.AudioResampler(format="s16", layout="mono", rate=rate_hz)
            for frame in _frames(container, stream):
                if not FILE_RATES_HZ[0] <= frame.sample_rate <= FILE_RATES_HZ[1]:
                    raise AudioError(f"the audio's sample rate of {frame.sample_rate} Hz is "
                                     f"outside {FILE_RATES_HZ[0]}-{FILE_RATES_HZ[1]} Hz")
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1))
                    n += chunks[-1].size
                if n > limit:
                    raise AudioError(f"the audio lasts more than the limit of {max_s:g} s")
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().reshape(-1))
    except AudioError:
        raise
    except (av.FFmpegError, ValueError, EOFError, IndexError) as err:
        raise AudioError(f"the audio cannot be decoded: {_reason(err)}") from None
    pcm = np.concatenate(chunks) if chunks else np.zeros(0, np.int16)
    if pcm.size == 0:
        raise AudioError("the audio holds no samples that could be decoded")
    if pcm.size > limit:
        raise AudioError(f"the audio lasts {pcm.size / rate_hz:.1f} s, more than the limit of "
                         f"{max_s:g} s")
    return _frozen(pcm, rate_hz)


def _frames(container, stream):
    """The stream's decoded frames; a damaged tail ends the stream instead of failing it, as a
    player would, once something decoded."""
    got = False
    try:
        for packet in container.demux(stream):
            for frame in packet.decode():
                got = True
                yield frame
    except av.FFmpegError:
        if not got:
            raise


def _reason(err: BaseException) -> str:
    text = str(err).strip() or type(err).__name__
    return text[:200]


class StreamResampler:
    """Mono int16 from ``from_hz`` to ``to_hz`` with PyAV, its filter state kept across pushes
    (live audio, chunk by chunk); ``push(None)`` flushes what the filter holds."""

    def __init__(self, from_hz: int, to_hz: int) -> None:
        self.from_hz = from_hz
        self._r = av.AudioResampler(format="s16", layout="mono", rate=to_hz)

    def push(self, pcm: np.ndarray | None) -> np.ndarray:
        if pcm is None:
            frames = self._r.resample(None)
        else:
            pcm = np.ascontiguousarray(pcm, np.int16).reshape(-1)
            if pcm.size == 0:
                return np.zeros(0, np.int16)
            frame = av.AudioFrame.from_ndarray(pcm[None], format="s16", layout="mono")
            frame.sample_rate = self.from_hz
            frames = self._r.resample(frame)
        out = [f.to_ndarray().reshape(-1) for f in frames]
        return np.concatenate(out) if out else np.zeros(0, np.int16)


def resample(pcm: np.ndarray, from_hz: int, to_hz: int) -> np.ndarray:
    """Mono int16 ``pcm`` from ``from_hz`` to ``to_hz`` (PyAV's resampler; a copy either way)."""
    pcm = np.ascontiguousarray(pcm, np.int16).reshape(-1)
    if from_hz == to_hz or pcm.size == 0:
        return pcm.copy()
    r = StreamResampler(from_hz, to_hz)
    return np.concatenate([r.push(pcm), r.push(None)])


def frame_levels(pcm: np.ndarray, rate_hz: int, hop_s: float = 0.01) -> np.ndarray:
    """RMS level of each ``hop_s`` block, in dB relative to full scale."""
    hop = max(1, round(rate_hz * hop_s))
    n = len(pcm) // hop
    if n == 0:
        return np.full(1, -120.0)
    x = pcm[: n * hop].astype(np.float32).reshape(n, hop) / 32768.0
    rms = np.sqrt(np.mean(x * x, axis=1))
    return 20.0 * np.log10(np.maximum(rms, 1e-6))


def spectral_flatness(pcm: np.ndarray, rate_hz: int) -> float:
    """Median spectral flatness (geometric / arithmetic mean of the power) over 100-3800 Hz, the
    band every source has (telephone audio included), of the 20 ms frames within 20 dB of the
    loudest; at 16 kHz, so a signal's rate does not change the figure."""
    x = resample(pcm, rate_hz, FLATNESS_HZ)
    win = FLATNESS_HZ // 50
    n = len(x) // win
    if n == 0:
        return 0.0
    frames = x[: n * win].astype(np.float32).reshape(n, win)
    level = np.sqrt(np.mean(frames * frames, axis=1)) + 1e-3
    loud = frames[20 * np.log10(level) > 20 * np.log10(level.max()) - 20.0][:1000]
    power = np.abs(np.fft.rfft(loud * np.hanning(win), axis=1)) ** 2 + 1e-10
    freqs = np.fft.rfftfreq(win, 1.0 / FLATNESS_HZ)
    power = power[:, (freqs >= 100) & (freqs <= 3800)]
    flat = np.exp(np.mean(np.log(power), axis=1)) / np.mean(power, axis=1)
    return float(np.median(flat))


def check_speech(audio: Audio) -> None:
    """Refuse audio that holds no speech to align.

    Raises:
        AudioError: shorter than 0.1 s, silent (below ``SILENT_DBFS`` throughout), or noise
            (flatness above ``NOISE_FLATNESS``).
    """
    if audio.duration_s < 0.1:
        raise AudioError(f"the audio lasts {audio.duration_s * 1e3:.0f} ms; speech needs at "
                         "least 100 ms")
    levels = frame_levels(audio.pcm, audio.sample_rate_hz)
    if levels.max() < SILENT_DBFS:
        raise AudioError(f"the audio is silent (its loudest 10 ms is {levels.max():.0f} dBFS)")
    flat = spectral_flatness(audio.pcm, audio.sample_rate_hz)
    if flat > NOISE_FLATNESS:
        raise AudioError(f"the audio sounds like noise, not speech (spectral flatness "
                         f"{flat:.2f}, speech stays under {NOISE_FLATNESS})")
